<?xml version="1.0"?>
<!-- The paper robot (docs/paper-4pcw.urdf) with XR4000-style coupled casters (the wheel driven through the steering axis): pcw-allocator reads it into
     exactly the preset coupled-4pcw (docs/urdf.md, "Transmissions"; tests/allocator/test_urdf_transmissions.py).
     The motors (rated torques, torque-speed curves) and energy coefficients are in coupled-4pcw.urdf.toml. -->
<robot name="coupled-4pcw">
  <link name="base_link">
    <!-- yaw inertia of a uniform 52 kg square plate of side 0.5 m: m L^2 / 6 -->
    <inertial><origin xyz="0 0 0"/><mass value="52.0"/>
      <inertia ixx="1.0833333333333333" ixy="0" ixz="0" iyy="1.0833333333333333" iyz="0" izz="2.1666666666666665"/></inertial>
    <visual><geometry><box size="0.5 0.5 0.05"/></geometry></visual>
    <collision><geometry><box size="0.5 0.5 0.05"/></geometry></collision>
  </link>
  <joint name="fl_steering" type="continuous">
    <parent link="base_link"/><child link="fl_caster"/>
    <origin xyz="0.25 0.25 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="fl_caster">
    <!-- I_s = 0.0056144 + (0.001 + 1.6 * 0.046^2) = 0.01 kg m^2 about the steering axis -->
    <inertial><origin xyz="0 0 0"/><mass value="3.4"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.0056144"/></inertial>
    <visual><origin xyz="-0.023 0 -0.02"/><geometry><box size="0.07 0.03 0.04"/></geometry></visual>
  </link>
  <joint name="fl_rolling" type="continuous">
    <parent link="fl_caster"/><child link="fl_wheel"/>
    <origin xyz="-0.046 0 -0.05" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="fl_wheel">
    <!-- I_r = 0.002 kg m^2 about the wheel axis (y) -->
    <inertial><origin xyz="0 0 0"/><mass value="1.6"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/></inertial>
    <visual><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry></visual>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry></collision>
  </link>
  <joint name="rl_steering" type="continuous">
    <parent link="base_link"/><child link="rl_caster"/>
    <origin xyz="-0.25 0.25 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="rl_caster">
    <!-- I_s = 0.0056144 + (0.001 + 1.6 * 0.046^2) = 0.01 kg m^2 about the steering axis -->
    <inertial><origin xyz="0 0 0"/><mass value="3.4"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.0056144"/></inertial>
    <visual><origin xyz="-0.023 0 -0.02"/><geometry><box size="0.07 0.03 0.04"/></geometry></visual>
  </link>
  <joint name="rl_rolling" type="continuous">
    <parent link="rl_caster"/><child link="rl_wheel"/>
    <origin xyz="-0.046 0 -0.05" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="rl_wheel">
    <!-- I_r = 0.002 kg m^2 about the wheel axis (y) -->
    <inertial><origin xyz="0 0 0"/><mass value="1.6"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/></inertial>
    <visual><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry></visual>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry></collision>
  </link>
  <joint name="rr_steering" type="continuous">
    <parent link="base_link"/><child link="rr_caster"/>
    <origin xyz="-0.25 -0.25 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="rr_caster">
    <!-- I_s = 0.0056144 + (0.001 + 1.6 * 0.046^2) = 0.01 kg m^2 about the steering axis -->
    <inertial><origin xyz="0 0 0"/><mass value="3.4"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.0056144"/></inertial>
    <visual><origin xyz="-0.023 0 -0.02"/><geometry><box size="0.07 0.03 0.04"/></geometry></visual>
  </link>
  <joint name="rr_rolling" type="continuous">
    <parent link="rr_caster"/><child link="rr_wheel"/>
    <origin xyz="-0.046 0 -0.05" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="rr_wheel">
    <!-- I_r = 0.002 kg m^2 about the wheel axis (y) -->
    <inertial><origin xyz="0 0 0"/><mass value="1.6"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/></inertial>
    <visual><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry></visual>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry></collision>
  </link>
  <joint name="fr_steering" type="continuous">
    <parent link="base_link"/><child link="fr_caster"/>
    <origin xyz="0.25 -0.25 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="fr_caster">
    <!-- I_s = 0.0056144 + (0.001 + 1.6 * 0.046^2) = 0.01 kg m^2 about the steering axis -->
    <inertial><origin xyz="0 0 0"/><mass value="3.4"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.0056144"/></inertial>
    <visual><origin xyz="-0.023 0 -0.02"/><geometry><box size="0.07 0.03 0.04"/></geometry></visual>
  </link>
  <joint name="fr_rolling" type="continuous">
    <parent link="fr_caster"/><child link="fr_wheel"/>
    <origin xyz="-0.046 0 -0.05" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="fr_wheel">
    <!-- I_r = 0.002 kg m^2 about the wheel axis (y) -->
    <inertial><origin xyz="0 0 0"/><mass value="1.6"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/></inertial>
    <visual><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry></visual>
    <collision><origin rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry></collision>
  </link>
  <!-- XR4000-style coupled casters as ros2_control writes them: a FourBarLinkageTransmission per caster,
       joint 1 the steering joint (actuator 1, the steering motor: 16:1), joint 2 the wheel joint (actuator
       2, the rolling motor: q_dot_a2 = a_2 (phi_dot + j_2 rho_dot) with a_2 = 12, j_2 = 1, so that G =
       [[12, 12], [0, 16]], the preset coupled-4pcw). -->
  <ros2_control name="casters" type="system">
    <hardware><plugin>mock_components/GenericSystem</plugin></hardware>
    <transmission name="fl_transmission">
      <plugin>transmission_interface/FourBarLinkageTransmission</plugin>
      <actuator name="fl_steering_motor" role="actuator1"><mechanical_reduction>16.0</mechanical_reduction></actuator>
      <actuator name="fl_rolling_motor" role="actuator2"><mechanical_reduction>12.0</mechanical_reduction></actuator>
      <joint name="fl_steering" role="joint1"><mechanical_reduction>1.0</mechanical_reduction></joint>
      <joint name="fl_rolling" role="joint2"><mechanical_reduction>1.0</mechanical_reduction></joint>
    </transmission>
    <transmission name="rl_transmission">
      <plugin>transmission_interface/FourBarLinkageTransmission</plugin>
      <actuator name="rl_steering_motor" role="actuator1"><mechanical_reduction>16.0</mechanical_reduction></actuator>
      <actuator name="rl_rolling_motor" role="actuator2"><mechanical_reduction>12.0</mechanical_reduction></actuator>
      <joint name="rl_steering" role="joint1"><mechanical_reduction>1.0</mechanical_reduction></joint>
      <joint name="rl_rolling" role="joint2"><mechanical_reduction>1.0</mechanical_reduction></joint>
    </transmission>
    <transmission name="rr_transmission">
      <plugin>transmission_interface/FourBarLinkageTransmission</plugin>
      <actuator name="rr_steering_motor" role="actuator1"><mechanical_reduction>16.0</mechanical_reduction></actuator>
      <actuator name="rr_rolling_motor" role="actuator2"><mechanical_reduction>12.0</mechanical_reduction></actuator>
      <joint name="rr_steering" role="joint1"><mechanical_reduction>1.0</mechanical_reduction></joint>
      <joint name="rr_rolling" role="joint2"><mechanical_reduction>1.0</mechanical_reduction></joint>
    </transmission>
    <transmission name="fr_transmission">
      <plugin>transmission_interface/FourBarLinkageTransmission</plugin>
      <actuator name="fr_steering_motor" role="actuator1"><mechanical_reduction>16.0</mechanical_reduction></actuator>
      <actuator name="fr_rolling_motor" role="actuator2"><mechanical_reduction>12.0</mechanical_reduction></actuator>
      <joint name="fr_steering" role="joint1"><mechanical_reduction>1.0</mechanical_reduction></joint>
      <joint name="fr_rolling" role="joint2"><mechanical_reduction>1.0</mechanical_reduction></joint>
    </transmission>
  </ros2_control>
</robot>
