<?xml version="1.0"?>
<!--
  KUKA LBR iiwa 14 R820, written for btmg-oc from published data.

  Frames: every link frame sits on its joint's axis and is parallel to `base` at the zero
  configuration, where the arm stands straight up. J1, J3, J5, J7 turn about +z; J2 and J6
  about +y, J4 about -y (the signs of KUKA's joint convention). Units: m, kg, kg*m^2, rad,
  rad/s, N*m.

  Kinematics (KUKA LBR iiwa 14 R820 datasheet): bending axes J2, J4, J6 at 0.360, 0.780 and
  1.180 m above the base, flange 0.126 m above J6 (1.306 m). The turning joints sit between:
  J1 at 0.1575 m, J3 at 0.5645 m, J5 at 0.9645 m, J7 at 1.261 m.

  Limits (datasheet): position +-170, +-120, +-170, +-120, +-170, +-120, +-175 deg; velocity
  85, 85, 100, 75, 130, 135, 135 deg/s; torque 320, 320, 176, 176, 110, 40, 40 N*m.

  Inertial parameters: the link masses, centres of mass and principal inertias of the iiwa 14
  model published in Drake (RobotLocomotion/drake,
  manipulation/models/iiwa_description/sdf/iiwa14_no_collision.sdf, which derives them from
  the IFL-CAMP iiwa_stack description), total 30.61 kg with the base. They are given there in
  link frames rotated about the joint axes; here they are rotated into the frames above
  (the rotations are axis permutations, so the tensors stay diagonal).

  Joint damping: 1.0 N*m*s/rad of viscous friction per joint, a modelling choice (the real
  drives' harmonic gears have joint friction of this order; the published description has
  none). Drake integrates it implicitly. It keeps the light wrist's rotational mode stable under
  a Cartesian impedance law computed every 4 ms: without it (or with 0.5) that mode grows
  into a limit cycle for some targets (measured by `python -m benchmarks.sim_sweep`; the
  table is in docs/runtime.md).

  Geometry: primitives only (cylinders and spheres sized to the arm's housings), so Drake
  needs no meshes and contact queries stay fast.
-->
<robot name="iiwa14">
  <material name="kuka_grey"><color rgba="0.55 0.55 0.58 1.0"/></material>
  <material name="kuka_orange"><color rgba="1.0 0.42 0.04 1.0"/></material>

  <link name="base">
    <inertial>
      <origin xyz="-0.1 0 0.07"/>
      <mass value="5.0"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.07875"/>
      <geometry><cylinder radius="0.11" length="0.1575"/></geometry>
      <material name="kuka_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.07875"/>
      <geometry><cylinder radius="0.11" length="0.1575"/></geometry>
    </collision>
  </link>

  <link name="link_1">
    <inertial>
      <origin xyz="0 -0.03 0.12"/>
      <mass value="5.76"/>
      <inertia ixx="0.033" ixy="0" ixz="0" iyy="0.0333" iyz="0" izz="0.0123"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.09"/>
      <geometry><cylinder radius="0.075" length="0.18"/></geometry>
      <material name="kuka_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.2025"/>
      <geometry><sphere radius="0.08"/></geometry>
      <material name="kuka_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.09"/>
      <geometry><cylinder radius="0.075" length="0.18"/></geometry>
    </collision>
  </link>

  <link name="link_2">
    <inertial>
      <origin xyz="-0.0003 0.042 0.059"/>
      <mass value="6.35"/>
      <inertia ixx="0.0305" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="0.0304"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.11"/>
      <geometry><cylinder radius="0.075" length="0.15"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.11"/>
      <geometry><cylinder radius="0.075" length="0.15"/></geometry>
    </collision>
  </link>

  <link name="link_3">
    <inertial>
      <origin xyz="0 0.03 0.13"/>
      <mass value="3.5"/>
      <inertia ixx="0.025" ixy="0" ixz="0" iyy="0.0238" iyz="0" izz="0.0076"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.09"/>
      <geometry><cylinder radius="0.07" length="0.18"/></geometry>
      <material name="kuka_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.2155"/>
      <geometry><sphere radius="0.075"/></geometry>
      <material name="kuka_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.09"/>
      <geometry><cylinder radius="0.07" length="0.18"/></geometry>
    </collision>
  </link>

  <link name="link_4">
    <inertial>
      <origin xyz="0 -0.034 0.067"/>
      <mass value="3.5"/>
      <inertia ixx="0.017" ixy="0" ixz="0" iyy="0.006" iyz="0" izz="0.0164"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.105"/>
      <geometry><cylinder radius="0.07" length="0.13"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.105"/>
      <geometry><cylinder radius="0.07" length="0.13"/></geometry>
    </collision>
  </link>

  <link name="link_5">
    <inertial>
      <origin xyz="-0.0001 -0.021 0.076"/>
      <mass value="3.5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.0087" iyz="0" izz="0.00449"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.09"/>
      <geometry><cylinder radius="0.065" length="0.18"/></geometry>
      <material name="kuka_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.2155"/>
      <geometry><sphere radius="0.065"/></geometry>
      <material name="kuka_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.09"/>
      <geometry><cylinder radius="0.065" length="0.18"/></geometry>
    </collision>
  </link>

  <link name="link_6">
    <inertial>
      <origin xyz="0 0.0004 0.0006"/>
      <mass value="1.8"/>
      <inertia ixx="0.0049" ixy="0" ixz="0" iyy="0.0036" iyz="0" izz="0.0047"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05"/>
      <geometry><cylinder radius="0.055" length="0.05"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.05"/>
      <geometry><cylinder radius="0.055" length="0.05"/></geometry>
    </collision>
  </link>

  <link name="link_7">
    <inertial>
      <origin xyz="0 0 0.02"/>
      <mass value="1.2"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0225"/>
      <geometry><cylinder radius="0.045" length="0.045"/></geometry>
      <material name="kuka_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0225"/>
      <geometry><cylinder radius="0.045" length="0.045"/></geometry>
    </collision>
  </link>

  <!-- The mechanical interface (ISO 9409 flange), 0.126 m above J6. -->
  <link name="flange"/>

  <joint name="joint_1" type="revolute">
    <parent link="base"/><child link="link_1"/>
    <origin xyz="0 0 0.1575"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="1.4835298641951802" effort="320"/>
    <dynamics damping="1.0" friction="0"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0 0 0.2025"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="1.4835298641951802" effort="320"/>
    <dynamics damping="1.0" friction="0"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0 0 0.2045"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="1.7453292519943295" effort="176"/>
    <dynamics damping="1.0" friction="0"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0 0 0.2155"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="1.3089969389957472" effort="176"/>
    <dynamics damping="1.0" friction="0"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0 0 0.1845"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="2.2689280275926285" effort="110"/>
    <dynamics damping="1.0" friction="0"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0 0 0.2155"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="2.356194490192345" effort="40"/>
    <dynamics damping="1.0" friction="0"/>
  </joint>
  <joint name="joint_7" type="revolute">
    <parent link="link_6"/><child link="link_7"/>
    <origin xyz="0 0 0.081"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0543261909900767" upper="3.0543261909900767" velocity="2.356194490192345" effort="40"/>
    <dynamics damping="1.0" friction="0"/>
  </joint>
  <joint name="flange_joint" type="fixed">
    <parent link="link_7"/><child link="flange"/>
    <origin xyz="0 0 0.045"/>
  </joint>

  <!-- Drake makes a joint actuator for each transmission; Pinocchio ignores them. -->
  <transmission name="joint_1_transmission" type="SimpleTransmission">
    <joint name="joint_1"/><actuator name="joint_1_motor"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission name="joint_2_transmission" type="SimpleTransmission">
    <joint name="joint_2"/><actuator name="joint_2_motor"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission name="joint_3_transmission" type="SimpleTransmission">
    <joint name="joint_3"/><actuator name="joint_3_motor"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission name="joint_4_transmission" type="SimpleTransmission">
    <joint name="joint_4"/><actuator name="joint_4_motor"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission name="joint_5_transmission" type="SimpleTransmission">
    <joint name="joint_5"/><actuator name="joint_5_motor"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission name="joint_6_transmission" type="SimpleTransmission">
    <joint name="joint_6"/><actuator name="joint_6_motor"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission name="joint_7_transmission" type="SimpleTransmission">
    <joint name="joint_7"/><actuator name="joint_7_motor"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
</robot>
