<?xml version="1.0"?>
<!-- Mantis hexapod as the SCOPE authors modelled it in Webots (docs/method.md, section 1).
     Each leg frame has x pointing outward from the body (coxa 0 = straight out sideways),
     z up; femur and tibia turn about -y so that a positive femur angle lifts the femur and a
     negative tibia angle folds the tibia down. Collision and inertia follow the Webots world's
     bounding objects (Webots derives a part's centre of mass and inertia from them): the body
     box 2.4 x 1 x 0.25 m centred 0.065 m above the coxa axes' plane; coxa 0.3 x 0.1 x 0.1;
     femur 1.5 long, 0.25 tall, 0.15 along its hinge axis; tibia 1.5 long, 0.15 tall, 0.1 along
     its hinge axis; foot spheres r 0.15. -->
<robot name="mantis">
  <link name="base_link">
    <!-- The body solid: a 200 kg box centred 0.065 m above the coxa axes. The robot node's own
         0.1 kg (no bounding object, so no inertia of its own in the world) is left out. -->
    <inertial>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <mass value="200.0"/>
      <inertia ixx="17.70833333" ixy="0" ixz="0" iyy="97.04166667" iyz="0" izz="112.6666667"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <geometry><box size="2.4 1.0 0.25"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <geometry><box size="2.4 1.0 0.25"/></geometry>
    </collision>
  </link>
  <joint name="RPC" type="revolute">
    <parent link="base_link"/>
    <child link="RP_coxa"/>
    <origin xyz="-1.2 -0.5 0" rpy="0 0 -1.570796326794897"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.2617993878" upper="0.2617993878" effort="1900" velocity="10"/>
  </joint>
  <link name="RP_coxa">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001666666667" ixy="0" ixz="0" iyy="0.008333333333" iyz="0" izz="0.008333333333"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </collision>
  </link>
  <joint name="RPF" type="revolute">
    <parent link="RP_coxa"/>
    <child link="RP_femur"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.6981317008" upper="1.3962634016" effort="3750" velocity="10"/>
  </joint>
  <link name="RP_femur">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.01416666667" ixy="0" ixz="0" iyy="0.3854166667" iyz="0" izz="0.37875"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </collision>
  </link>
  <joint name="RPT" type="revolute">
    <parent link="RP_femur"/>
    <child link="RP_tibia"/>
    <origin xyz="1.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.6179938780" upper="-1.8325957146" effort="2050" velocity="10"/>
  </joint>
  <link name="RP_tibia">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.005416666667" ixy="0" ixz="0" iyy="0.37875" iyz="0" izz="0.3766666667"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </collision>
  </link>
  <joint name="RP_foot_fixed" type="fixed">
    <parent link="RP_tibia"/>
    <child link="RP_foot"/>
    <origin xyz="1.6 0 0" rpy="0 0 0"/>
  </joint>
  <link name="RP_foot">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.009" ixy="0" ixz="0" iyy="0.009" iyz="0" izz="0.009"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </collision>
  </link>
  <joint name="RMC" type="revolute">
    <parent link="base_link"/>
    <child link="RM_coxa"/>
    <origin xyz="0.0 -0.7 0" rpy="0 0 -1.570796326794897"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.2617993878" upper="0.2617993878" effort="1900" velocity="10"/>
  </joint>
  <link name="RM_coxa">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001666666667" ixy="0" ixz="0" iyy="0.008333333333" iyz="0" izz="0.008333333333"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </collision>
  </link>
  <joint name="RMF" type="revolute">
    <parent link="RM_coxa"/>
    <child link="RM_femur"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.6981317008" upper="1.3962634016" effort="3750" velocity="10"/>
  </joint>
  <link name="RM_femur">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.01416666667" ixy="0" ixz="0" iyy="0.3854166667" iyz="0" izz="0.37875"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </collision>
  </link>
  <joint name="RMT" type="revolute">
    <parent link="RM_femur"/>
    <child link="RM_tibia"/>
    <origin xyz="1.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.6179938780" upper="-1.8325957146" effort="2050" velocity="10"/>
  </joint>
  <link name="RM_tibia">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.005416666667" ixy="0" ixz="0" iyy="0.37875" iyz="0" izz="0.3766666667"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </collision>
  </link>
  <joint name="RM_foot_fixed" type="fixed">
    <parent link="RM_tibia"/>
    <child link="RM_foot"/>
    <origin xyz="1.6 0 0" rpy="0 0 0"/>
  </joint>
  <link name="RM_foot">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.009" ixy="0" ixz="0" iyy="0.009" iyz="0" izz="0.009"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </collision>
  </link>
  <joint name="RAC" type="revolute">
    <parent link="base_link"/>
    <child link="RA_coxa"/>
    <origin xyz="1.2 -0.5 0" rpy="0 0 -1.570796326794897"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.2617993878" upper="0.2617993878" effort="1900" velocity="10"/>
  </joint>
  <link name="RA_coxa">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001666666667" ixy="0" ixz="0" iyy="0.008333333333" iyz="0" izz="0.008333333333"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </collision>
  </link>
  <joint name="RAF" type="revolute">
    <parent link="RA_coxa"/>
    <child link="RA_femur"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.6981317008" upper="1.3962634016" effort="3750" velocity="10"/>
  </joint>
  <link name="RA_femur">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.01416666667" ixy="0" ixz="0" iyy="0.3854166667" iyz="0" izz="0.37875"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </collision>
  </link>
  <joint name="RAT" type="revolute">
    <parent link="RA_femur"/>
    <child link="RA_tibia"/>
    <origin xyz="1.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.6179938780" upper="-1.8325957146" effort="2050" velocity="10"/>
  </joint>
  <link name="RA_tibia">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.005416666667" ixy="0" ixz="0" iyy="0.37875" iyz="0" izz="0.3766666667"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </collision>
  </link>
  <joint name="RA_foot_fixed" type="fixed">
    <parent link="RA_tibia"/>
    <child link="RA_foot"/>
    <origin xyz="1.6 0 0" rpy="0 0 0"/>
  </joint>
  <link name="RA_foot">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.009" ixy="0" ixz="0" iyy="0.009" iyz="0" izz="0.009"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </collision>
  </link>
  <joint name="LPC" type="revolute">
    <parent link="base_link"/>
    <child link="LP_coxa"/>
    <origin xyz="-1.2 0.5 0" rpy="0 0 1.570796326794897"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.2617993878" upper="0.2617993878" effort="1900" velocity="10"/>
  </joint>
  <link name="LP_coxa">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001666666667" ixy="0" ixz="0" iyy="0.008333333333" iyz="0" izz="0.008333333333"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </collision>
  </link>
  <joint name="LPF" type="revolute">
    <parent link="LP_coxa"/>
    <child link="LP_femur"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.6981317008" upper="1.3962634016" effort="3750" velocity="10"/>
  </joint>
  <link name="LP_femur">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.01416666667" ixy="0" ixz="0" iyy="0.3854166667" iyz="0" izz="0.37875"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </collision>
  </link>
  <joint name="LPT" type="revolute">
    <parent link="LP_femur"/>
    <child link="LP_tibia"/>
    <origin xyz="1.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.6179938780" upper="-1.8325957146" effort="2050" velocity="10"/>
  </joint>
  <link name="LP_tibia">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.005416666667" ixy="0" ixz="0" iyy="0.37875" iyz="0" izz="0.3766666667"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </collision>
  </link>
  <joint name="LP_foot_fixed" type="fixed">
    <parent link="LP_tibia"/>
    <child link="LP_foot"/>
    <origin xyz="1.6 0 0" rpy="0 0 0"/>
  </joint>
  <link name="LP_foot">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.009" ixy="0" ixz="0" iyy="0.009" iyz="0" izz="0.009"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </collision>
  </link>
  <joint name="LMC" type="revolute">
    <parent link="base_link"/>
    <child link="LM_coxa"/>
    <origin xyz="0.0 0.7 0" rpy="0 0 1.570796326794897"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.2617993878" upper="0.2617993878" effort="1900" velocity="10"/>
  </joint>
  <link name="LM_coxa">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001666666667" ixy="0" ixz="0" iyy="0.008333333333" iyz="0" izz="0.008333333333"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </collision>
  </link>
  <joint name="LMF" type="revolute">
    <parent link="LM_coxa"/>
    <child link="LM_femur"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.6981317008" upper="1.3962634016" effort="3750" velocity="10"/>
  </joint>
  <link name="LM_femur">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.01416666667" ixy="0" ixz="0" iyy="0.3854166667" iyz="0" izz="0.37875"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </collision>
  </link>
  <joint name="LMT" type="revolute">
    <parent link="LM_femur"/>
    <child link="LM_tibia"/>
    <origin xyz="1.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.6179938780" upper="-1.8325957146" effort="2050" velocity="10"/>
  </joint>
  <link name="LM_tibia">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.005416666667" ixy="0" ixz="0" iyy="0.37875" iyz="0" izz="0.3766666667"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </collision>
  </link>
  <joint name="LM_foot_fixed" type="fixed">
    <parent link="LM_tibia"/>
    <child link="LM_foot"/>
    <origin xyz="1.6 0 0" rpy="0 0 0"/>
  </joint>
  <link name="LM_foot">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.009" ixy="0" ixz="0" iyy="0.009" iyz="0" izz="0.009"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </collision>
  </link>
  <joint name="LAC" type="revolute">
    <parent link="base_link"/>
    <child link="LA_coxa"/>
    <origin xyz="1.2 0.5 0" rpy="0 0 1.570796326794897"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.2617993878" upper="0.2617993878" effort="1900" velocity="10"/>
  </joint>
  <link name="LA_coxa">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001666666667" ixy="0" ixz="0" iyy="0.008333333333" iyz="0" izz="0.008333333333"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <geometry><box size="0.3 0.1 0.1"/></geometry>
    </collision>
  </link>
  <joint name="LAF" type="revolute">
    <parent link="LA_coxa"/>
    <child link="LA_femur"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.6981317008" upper="1.3962634016" effort="3750" velocity="10"/>
  </joint>
  <link name="LA_femur">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.01416666667" ixy="0" ixz="0" iyy="0.3854166667" iyz="0" izz="0.37875"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.15 0.25"/></geometry>
    </collision>
  </link>
  <joint name="LAT" type="revolute">
    <parent link="LA_femur"/>
    <child link="LA_tibia"/>
    <origin xyz="1.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.6179938780" upper="-1.8325957146" effort="2050" velocity="10"/>
  </joint>
  <link name="LA_tibia">
    <inertial>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.005416666667" ixy="0" ixz="0" iyy="0.37875" iyz="0" izz="0.3766666667"/>
    </inertial>
    <visual>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.75 0 0" rpy="0 0 0"/>
      <geometry><box size="1.5 0.1 0.15"/></geometry>
    </collision>
  </link>
  <joint name="LA_foot_fixed" type="fixed">
    <parent link="LA_tibia"/>
    <child link="LA_foot"/>
    <origin xyz="1.6 0 0" rpy="0 0 0"/>
  </joint>
  <link name="LA_foot">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.009" ixy="0" ixz="0" iyy="0.009" iyz="0" izz="0.009"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.15"/></geometry>
    </collision>
  </link>
</robot>
