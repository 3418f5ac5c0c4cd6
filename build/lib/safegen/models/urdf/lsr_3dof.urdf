<?xml version="1.0"?>
<!--
  3-DoF planar arm of the Chair of Automatic Control Engineering (LSR), TU Munich:
  the experimental platform of Cong Li's dissertation, Appendix A.1, eqs. (A.1)-(A.3).

  What the dissertation gives:
    * planar, moving in the horizontal plane: all three joint axes are vertical (z), so
      gravity (-z) has no effect on the joint torques (G(q) = 0 identically, as (A.1) says);
    * link lengths l1 = 0.30 m, l2 = 0.24 m, l3 = 0.34 m (joint 1 -> joint 2 -> joint 3 -> tool);
    * viscous friction F = f I with the same f on all joints; three Maxon torque motors
      with 1:100 gearing.

  What it does NOT give, and what is assumed here (plausible, documented values):
    * Every link frame sits at its joint with x along the link, so the centre of mass is
      placed ON the link axis (c_y = c_z = 0).  This is what makes M(q) in (A.1) contain
      only cosines; an off-axis COM would add sin terms that (A.1) does not have.
    * Each link = a uniform aluminium rectangular tube (40 x 40 mm section, mass m_b) plus
      the motor/gear unit of the NEXT joint (solid cylinder, radius r, height h, mass m_m,
      centred at x = l); link 3 carries a light tool flange instead of a motor:
        link1: l = 0.30, m_b = 1.0, m_m = 2.0 (Maxon motor + 1:100 gearhead of joint 2) -> m = 3.0 kg, c_x = 0.25 m
        link2: l = 0.24, m_b = 0.8, m_m = 1.5 (motor + gearhead of joint 3)              -> m = 2.3 kg, c_x = 0.19826 m
        link3: l = 0.34, m_b = 0.6, m_m = 1.0 (tool flange + gripper)                    -> m = 1.6 kg, c_x = 0.27625 m
      I_zz about the COM: tube m_b l^2/12 about its centre, motor as a point mass plus its own
      I_m (8e-4, 6e-4, 2e-4 kg m^2), moved to the COM by the parallel-axis theorem; I_yy = I_zz,
      I_xx small (only m, m c_x and I_zz matter for the planar dynamics).
      Why these masses and not a bare-link estimate: with the printed k2 = 25 N m s/rad at
      h = 1 ms the discrete velocity loop needs h k2 < 2 lambda_min(M(q)).  A first estimate
      (1.6 / 1.2 / 0.6 kg) gave lambda_min(M) = 0.0067 kg m^2 (h k2 / lambda_min = 3.7): the
      closed loop diverged within 20 ms of the reference starting.  These masses give
      lambda_min(M) >= 0.0145 kg m^2 (ratio <= 1.7) on the scenario's workspace.  The real
      arm's 1:100 gears also add reflected rotor inertia on the diagonal of M, which (A.1) does
      not model (its m12 and m22 share p5, m13, m23 and m33 share p8), so it is left out here.
      The motor of joint 1 sits on the fixed base and does not appear.
    * Viscous friction f = 2.0 N m s / rad on every joint (<dynamics damping>): output-side
      friction of a 1:100 gear train, between the f = 1.1 and 5.3 of the 2-DoF example of
      Sec. 2.5 ([66]).
    * Joint limits +-2.8 rad, 30 N m, 3 rad/s: assumptions (the experiments of Sec. 2.6 stay
      inside [-0.15, 1.8] rad).
  A payload at the end effector is a point mass at frame "ee" (see safegen.rigidbody.lsr_3dof).
-->
<robot name="lsr_3dof">
  <link name="base_link"/>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" effort="30" velocity="3"/>
    <dynamics damping="2.0" friction="0.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.0233" iyz="0" izz="0.0233"/>
    </inertial>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" effort="30" velocity="3"/>
    <dynamics damping="2.0" friction="0.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.19826 0 0" rpy="0 0 0"/>
      <mass value="2.3"/>
      <inertia ixx="0.0015" ixy="0" ixz="0" iyy="0.011952" iyz="0" izz="0.011952"/>
    </inertial>
  </link>

  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.24 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" effort="30" velocity="3"/>
    <dynamics damping="2.0" friction="0.0"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.27625 0 0" rpy="0 0 0"/>
      <mass value="1.6"/>
      <inertia ixx="0.0008" ixy="0" ixz="0" iyy="0.016818" iyz="0" izz="0.016818"/>
    </inertial>
  </link>

  <joint name="ee_joint" type="fixed">
    <parent link="link3"/>
    <child link="ee"/>
    <origin xyz="0.34 0 0" rpy="0 0 0"/>
  </joint>
  <link name="ee"/>
</robot>
