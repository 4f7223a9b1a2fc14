<?xml version="1.0"?>
<!--
  Cart-pole for balance tasks (the classic Barto-Sutton-Anderson figures used by Gym's CartPole:
  cart 1 kg, pole 0.1 kg and 1 m long, i.e. CoM 0.5 m above the hinge, force limit 10 N).
  World frame: z up, the cart slides along +x, the pole rotates about +y and is upright at 0 rad
  (a positive angle tips the pole towards +x).
  Load with a FIXED base: the rail is the world and carries no mass.
  The pole is a uniform rod: I = m L^2 / 12 = 0.1 * 1 / 12 about its CoM (x and y axes).
  Checked against the closed-form equations of motion in crates/ceer-sim/tests/invariants.rs.
-->
<robot name="cartpole">
  <link name="rail">
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="4.8"/></geometry>
    </visual>
  </link>

  <link name="cart">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <!-- solid box 0.4 x 0.3 x 0.2 m -->
      <inertia ixx="0.010833333333333334" iyy="0.016666666666666666" izz="0.020833333333333332"
               ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual><geometry><box size="0.4 0.3 0.2"/></geometry></visual>
    <collision><geometry><box size="0.4 0.3 0.2"/></geometry></collision>
  </link>

  <link name="pole">
    <inertial>
      <origin xyz="0 0 0.5" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.008333333333333333" iyy="0.008333333333333333" izz="0.00002"
               ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.5" rpy="0 0 0"/>
      <geometry><cylinder radius="0.02" length="1.0"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.5" rpy="0 0 0"/>
      <geometry><cylinder radius="0.02" length="1.0"/></geometry>
    </collision>
  </link>

  <!-- marker frame at the free end of the pole -->
  <link name="pole_tip"/>

  <joint name="slider" type="prismatic">
    <parent link="rail"/>
    <child link="cart"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.4" upper="2.4" effort="10" velocity="10"/>
  </joint>

  <joint name="hinge" type="continuous">
    <parent link="cart"/>
    <child link="pole"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="0" velocity="20"/>
  </joint>

  <joint name="pole_tip_joint" type="fixed">
    <parent link="pole"/>
    <child link="pole_tip"/>
    <origin xyz="0 0 1.0" rpy="0 0 0"/>
  </joint>
</robot>
