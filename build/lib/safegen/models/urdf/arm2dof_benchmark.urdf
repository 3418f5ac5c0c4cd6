<?xml version="1.0"?>
<!--
  The planar 2-DoF benchmark arm of Sec. 2.5.1 (refs [20], [66] of the dissertation) as a URDF, so that
  MuJoCo can simulate it (`safegen run blf_cl_2dof -\-plant mujoco`).

  The dissertation prints only the grouped model (models/arm2dof.py):
      M(q) = [[p1 + 2 p3 cos q2, p2 + p3 cos q2], [p2 + p3 cos q2, p2]],  G = 0,  F = diag(f1, f2)
  with theta* = [p1, p2, p3, f1, f2] = [3.473, 0.196, 0.242, 5.3, 1.1].  A two-link arm moving in the
  horizontal plane (both axes vertical: G = 0) has exactly this structure with
      p2 = I2 + m2 c2^2,   p3 = m2 l1 c2,   p1 = (I1 + m1 c1^2) + p2 + m2 l1^2
  (Ii about the link's centre of mass, ci its distance from the joint, l1 the first link's length).
  The print fixes three combinations, not the links; this is one exact realisation, chosen here:
      l1 = 1 m, c2 = 0.5 m  ->  m2 = p3 / (l1 c2) = 0.484 kg,  I2 = p2 - m2 c2^2 = 0.075 kg m^2;
      m1 = 1 kg, c1 = 0.5 m ->  I1 = p1 - p2 - m2 l1^2 - m1 c1^2 = 2.543 kg m^2.
  Any other choice with the same p1, p2, p3 has the same joint-space dynamics.  The joint damping is the
  printed viscous friction f1, f2.  I_xx is small and I_yy = I_zz (only I_zz acts in the plane).
  safegen check blf_cl_2dof -\-plant mujoco compares this URDF on MuJoCo with the printed model.
-->
<robot name="arm2dof_benchmark">
  <link name="base_link"/>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.3" upper="6.3" effort="200" velocity="20"/>
    <dynamics damping="5.3" friction="0.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="2.543" iyz="0" izz="2.543"/>
    </inertial>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.3" upper="6.3" effort="200" velocity="20"/>
    <dynamics damping="1.1" friction="0.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="0.484"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.075" iyz="0" izz="0.075"/>
    </inertial>
  </link>

  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>
