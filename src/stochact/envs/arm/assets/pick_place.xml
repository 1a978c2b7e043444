<!-- PickPlace: a cuboid (2 x 1 x 3 cm) to lift and place inside the hollow of a target "O"
(visual ring on the table, hollow radius 1.65 cm). The env places both at reset. -->
<mujoco model="stochact_pick_place">
  <include file="arm_common.xml"/>
  <worldbody>
    <light pos="0 0 1.2" dir="0 0 -1" directional="true" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <camera name="top" pos="0 0 0.62" xyaxes="0 1 0 -1 0 0" fovy="30"/>
    <body name="cube" pos="0 -0.08 0.015">
      <freejoint name="cube"/>
      <geom name="cube" type="box" size="0.01 0.005 0.015" mass="0.015" rgba="0.95 0.6 0.1 1"
            friction="1 0.01 0.001" condim="4"/>
    </body>
    <body name="target" pos="0 0.06 0">
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="0.0190 0.0000 0.0005" euler="0 0 1.5708" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="0.0176 0.0073 0.0005" euler="0 0 1.9635" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="0.0134 0.0134 0.0005" euler="0 0 2.3562" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="0.0073 0.0176 0.0005" euler="0 0 2.7489" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="0.0000 0.0190 0.0005" euler="0 0 3.1416" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="-0.0073 0.0176 0.0005" euler="0 0 3.5343" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="-0.0134 0.0134 0.0005" euler="0 0 3.9270" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="-0.0176 0.0073 0.0005" euler="0 0 4.3197" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="-0.0190 0.0000 0.0005" euler="0 0 4.7124" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="-0.0176 -0.0073 0.0005" euler="0 0 5.1051" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="-0.0134 -0.0134 0.0005" euler="0 0 5.4978" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="-0.0073 -0.0176 0.0005" euler="0 0 5.8905" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="-0.0000 -0.0190 0.0005" euler="0 0 6.2832" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="0.0073 -0.0176 0.0005" euler="0 0 6.6759" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="0.0134 -0.0134 0.0005" euler="0 0 7.0686" rgba="0.9 0.1 0.1 1"/>
      <geom class="visual" type="box" size="0.0035 0.0025 0.0005" pos="0.0176 -0.0073 0.0005" euler="0 0 7.4613" rgba="0.9 0.1 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
