<!-- PushPen: a pen (capsule) lying across the table in front of the tool; the goal line is a visual
strip 30 cm ahead. The env places the pen at reset. -->
<mujoco model="stochact_push_pen">
  <include file="arm_common.xml"/>
  <worldbody>
    <light pos="0 0 1.2" dir="0 0 -1" directional="true" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <camera name="top" pos="0 0.05 0.75" xyaxes="0 1 0 -1 0 0" fovy="32"/>
    <body name="pen" pos="0 -0.12 0.006">
      <freejoint name="pen"/>
      <geom name="pen" type="capsule" size="0.006 0.059" euler="0 1.5707963 0" mass="0.015"
            rgba="0.1 0.3 0.85 1" friction="0.35 0.005 0.01" condim="6"/>
      <geom class="visual" type="capsule" size="0.0062 0.01" pos="0.055 0 0" euler="0 1.5707963 0" rgba="0.9 0.9 0.9 1"/>
    </body>
    <geom name="goal_line" class="visual" type="box" size="0.15 0.002 0.0005" pos="0 0.2 0.0005" rgba="0.1 0.7 0.2 1"/>
  </worldbody>
</mujoco>
