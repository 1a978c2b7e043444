<!-- Reach: three 6 cm tall blocks between the tool's home and the target "X" (visual only).
The env places the blocks and the target at reset. -->
<mujoco model="stochact_reach">
  <include file="arm_common.xml"/>
  <worldbody>
    <light pos="0 0 1.2" dir="0 0 -1" directional="true" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <camera name="top" pos="0 0 0.62" xyaxes="0 1 0 -1 0 0" fovy="30"/>
    <body name="obstacle_0" pos="0 0 0.03">
      <geom name="obstacle_0" type="box" size="0.018 0.018 0.03" rgba="0.2 0.35 0.8 1"/>
    </body>
    <body name="obstacle_1" pos="0.1 0 0.03">
      <geom name="obstacle_1" type="box" size="0.018 0.018 0.03" rgba="0.2 0.35 0.8 1"/>
    </body>
    <body name="obstacle_2" pos="0 0.1 0.03">
      <geom name="obstacle_2" type="box" size="0.018 0.018 0.03" rgba="0.2 0.35 0.8 1"/>
    </body>
    <body name="target" pos="0.1 0.1 0">
      <geom class="visual" type="box" size="0.014 0.002 0.0005" pos="0 0 0.0005" euler="0 0 0.785398" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.014 0.002 0.0005" pos="0 0 0.0005" euler="0 0 -0.785398" rgba="0.9 0.1 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
