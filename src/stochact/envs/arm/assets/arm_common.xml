<!-- Shared by every arm scene: physics options, the table and the mocap-driven two-finger tool.

The tool is a body with three slide joints welded to a mocap body (as Gymnasium-Robotics' Fetch):
the env moves the mocap target by whole 1 cm steps and the weld drags the tool there through the
contact solver, so the tool is stopped by whatever it touches. Its frame origin (site "ee") is the
fingertip level. Fingers slide along x under position actuators; grasping is friction only.
Positions are in metres; the table top is z = 0. -->
<mujoco>
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="640" offheight="640"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.3 0.3 0.3" specular="0 0 0"/>
  </visual>

  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
    <default class="finger">
      <geom type="box" size="0.003 0.008 0.02" pos="0 0 0.02" mass="0.02" rgba="0.25 0.25 0.3 1"
            friction="1.5 0.01 0.001" condim="4"/>
      <joint type="slide" range="0 0.023" damping="4" armature="0.001"/>
    </default>
  </default>

  <worldbody>
    <geom name="table" type="box" size="0.3 0.3 0.01" pos="0 0 -0.01" rgba="0.82 0.74 0.62 1"
          friction="0.6 0.005 0.0001"/>
    <body name="mocap" mocap="true" pos="0 0 0"/>
    <body name="tool" pos="0 0 0" gravcomp="1">
      <joint name="tool_x" type="slide" axis="1 0 0" damping="1"/>
      <joint name="tool_y" type="slide" axis="0 1 0" damping="1"/>
      <joint name="tool_z" type="slide" axis="0 0 1" damping="1"/>
      <site name="ee" pos="0 0 0" size="0.003" rgba="1 1 0 1" group="2"/>
      <geom name="palm" type="box" pos="0 0 0.05" size="0.012 0.012 0.01" mass="0.3" rgba="0.3 0.3 0.35 1"/>
      <geom name="stem" class="visual" type="cylinder" pos="0 0 0.1" size="0.008 0.04" rgba="0.5 0.5 0.55 1"/>
      <body name="finger_l" pos="-0.026 0 0" gravcomp="1">
        <joint name="finger_l" class="finger" axis="1 0 0"/>
        <geom name="finger_l" class="finger"/>
      </body>
      <body name="finger_r" pos="0.026 0 0" gravcomp="1">
        <joint name="finger_r" class="finger" axis="-1 0 0"/>
        <geom name="finger_r" class="finger"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="finger_l" body2="finger_r"/>
  </contact>

  <equality>
    <weld body1="mocap" body2="tool" solref="0.03 1"/>
  </equality>

  <actuator>
    <position name="finger_l" joint="finger_l" kp="60" ctrlrange="0 0.023" forcerange="-8 8"/>
    <position name="finger_r" joint="finger_r" kp="60" ctrlrange="0 0.023" forcerange="-8 8"/>
  </actuator>
</mujoco>
