<?xml version="1.0"?>
<!-- Crazyflie 2.x in the "X" configuration, written for quadmppi.
     Facts from the gym-pybullet-drones CF2X model (see docs/design.md); every coefficient the
     simulator needs is an attribute of <properties>, read by quadmppi.params.load_params.
     Units: SI; kf in N/RPM^2, km in N*m/RPM^2, drag coefficients in kg/rad.
     Props sit at (±L/√2, ±L/√2, 0) with L = 0.0397 m, in the official motor order
     0 (+,−), 1 (−,−), 2 (−,+), 3 (+,+). -->
<robot name="cf2x">
  <properties arm="0.0397" kf="3.16e-10" km="7.94e-12" thrust2weight="2.25" gravity="9.8"
              prop_radius="2.31348e-2" gnd_eff_coeff="11.36859"
              drag_coeff_xy="9.1785e-7" drag_coeff_z="10.311e-7"
              dw_coeff_1="2267.18" dw_coeff_2="0.16" dw_coeff_3="-0.11"
              collision_radius="0.06" collision_height="0.025"/>

  <link name="base_link">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="0.027"/>
      <inertia ixx="1.4e-5" ixy="0.0" ixz="0.0" iyy="1.4e-5" iyz="0.0" izz="2.17e-5"/>
    </inertial>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><box size="0.09 0.012 0.008"/></geometry>
    </visual>
    <visual>
      <origin rpy="0 0 1.5707963" xyz="0 0 0"/>
      <geometry><box size="0.09 0.012 0.008"/></geometry>
    </visual>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.025"/></geometry>
    </collision>
  </link>

  <link name="prop0_link">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><cylinder radius="0.0231348" length="0.002"/></geometry></visual>
  </link>
  <joint name="prop0_joint" type="fixed">
    <parent link="base_link"/><child link="prop0_link"/>
    <origin rpy="0 0 0" xyz="0.028072 -0.028072 0"/>
  </joint>

  <link name="prop1_link">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><cylinder radius="0.0231348" length="0.002"/></geometry></visual>
  </link>
  <joint name="prop1_joint" type="fixed">
    <parent link="base_link"/><child link="prop1_link"/>
    <origin rpy="0 0 0" xyz="-0.028072 -0.028072 0"/>
  </joint>

  <link name="prop2_link">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><cylinder radius="0.0231348" length="0.002"/></geometry></visual>
  </link>
  <joint name="prop2_joint" type="fixed">
    <parent link="base_link"/><child link="prop2_link"/>
    <origin rpy="0 0 0" xyz="-0.028072 0.028072 0"/>
  </joint>

  <link name="prop3_link">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><cylinder radius="0.0231348" length="0.002"/></geometry></visual>
  </link>
  <joint name="prop3_joint" type="fixed">
    <parent link="base_link"/><child link="prop3_link"/>
    <origin rpy="0 0 0" xyz="0.028072 0.028072 0"/>
  </joint>
</robot>
