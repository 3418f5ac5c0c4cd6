<?xml version="1.0"?>
<!--
  Planar 2-DoF arm in the vertical plane for the tool tasks of Sec. 3.4.1 (issblf_tool_2dof).

  The dissertation cites this robot's model ([79]) without numbers.  Chosen here (documented):
    * link lengths l1 = 1.2 m, l2 = 1.0 m: with q(0) = 0 (as printed) the wrist is at (2.2, 0) and
      the tool tip at (2.2 + l_t0 cos q_t0, l_t0 sin q_t0), which lies within the printed buffer
      epsilon = 0.3 of the start p_d(0) = c + (r, 0) of each of the four task circles, and the wrist
      reach 2.2 m covers all four circles with their tools;
    * light aluminium links modelled as uniform rods, m1 = 1.0 kg, m2 = 0.6 kg (I_zz = m l^2 / 12
      about the centre), viscous friction 0.2 N m s/rad per joint;
    * gravity acts in the plane of motion (-y), so the arm falls when tau = 0: at t = 0 the printed
      tau(0) = 0 is not an equilibrium and the time-delay estimate has to pick the load up.
  The tool (length l_t, grasp angle q_t, both unknown to the controller and drifting) is massless
  and lives in the plant model (models/issblf_tool_2dof.py), not in this URDF.
-->
<robot name="planar_2dof">
  <link name="base_link"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="100" velocity="5"/>
    <dynamics damping="0.2" friction="0.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.6 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.12" iyz="0" izz="0.12"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="100" velocity="5"/>
    <dynamics damping="0.2" friction="0.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/>
    </inertial>
  </link>
  <joint name="wrist_joint" type="fixed">
    <parent link="link2"/>
    <child link="wrist"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="wrist"/>
</robot>
