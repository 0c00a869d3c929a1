<?xml version="1.0"?>
<!--
  Tool peg45: a cubic peg with 45 mm sides and 0.10 m long, mounted on the flange along its z
  axis; the frame `tcp` is the centre of the peg's tip face, z pointing out of the tool.
  Solid aluminium (2700 kg/m^3): m = 2700 * 0.045 * 0.045 * 0.10 = 0.5468 kg; inertia of a
  box about its centre, m/12 (b^2 + c^2). The visual material `peg_aluminium` is only its
  colour; friction and the contact model are set on the collision geometry below.
  The root link is welded to the arm's `flange` frame by btmg_oc.robot.
-->
<robot name="peg45" xmlns:drake="http://drake.mit.edu">
  <material name="peg_aluminium"><color rgba="0.75 0.75 0.78 1.0"/></material>
  <link name="peg45">
    <inertial>
      <origin xyz="0 0 0.05"/>
      <mass value="0.5468"/>
      <inertia ixx="5.4794e-4" ixy="0" ixz="0" iyy="5.4794e-4" iyz="0" izz="1.8455e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05"/>
      <geometry><box size="0.045 0.045 0.10"/></geometry>
      <material name="peg_aluminium"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.05"/>
      <geometry><box size="0.045 0.045 0.10"/></geometry>
      <!-- Read by Drake only: aluminium on the objects' plastic or wood, and a rigid peg under
           hydroelastic contact. -->
      <drake:proximity_properties>
        <drake:mu_static value="0.4"/>
        <drake:mu_dynamic value="0.3"/>
        <drake:rigid_hydroelastic/>
        <drake:mesh_resolution_hint value="0.045"/>
      </drake:proximity_properties>
    </collision>
  </link>
  <link name="tcp"/>
  <joint name="tcp_joint" type="fixed">
    <parent link="peg45"/><child link="tcp"/>
    <origin xyz="0 0 0.10"/>
  </joint>
</robot>
