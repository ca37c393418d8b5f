<?xml version="1.0" encoding="utf-8"?>
<robot name="WuKongIV">
  <!-- keyest model of Wukong-IV: the lab's measured masses and inertias, joint limits and
       primitive collisions; visual meshes removed. Fixed joints (waist, arms, tiptoes) are merged
       into their parents by keyest-sim's loader before the multibody is built. -->
  <link name="SACRUM">
    <inertial>
      <mass value="0" />
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0" />
    </inertial>
  </link>

  <link name="BASE_INER">
    <inertial>
      <origin xyz="0.00096078 -2.1928E-05 -0.025162" />
      <mass value="3.2422" />
      <inertia ixx="0.01008488" ixy="-8.7E-07" ixz="-0.00016364" iyy="0.00548956" iyz="-2.8E-07" izz="0.00997073" />
    </inertial>
  </link>

  <joint name="Base2Iner" type="fixed">
    <parent link="SACRUM" />
    <child link="BASE_INER" />
  </joint>

  <link name="TORSO">
    <inertial>
      <origin xyz="0.002727 0.00010666 0.18215" />
      <mass value="14.544" />
      <inertia ixx="0.44797196" ixy="-0.00008178" ixz="-0.00554868" iyy="0.34075748" iyz="0.00021549" izz="0.17876604" />
    </inertial>
    <collision>
      <origin xyz="0 0 0.15" />
      <geometry>
        <box size="0.2 0.31 0.48"/>
      </geometry>
    </collision>
  </link>

  <joint name="Waist" type="fixed">
    <origin xyz="0.00010001 0 0.03751" />
    <parent link="SACRUM" />
    <child link="TORSO" />
    <axis xyz="0 0 1" />
    <limit lower="-0.698" upper="0.698" effort="84" velocity="7.85" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="SCAPULA_R">
    <inertial>
      <origin xyz="-0.017297 -0.00031922 -0.0027747" />
      <mass value="1.0094" />
      <inertia ixx="0.00072781" ixy="0.00000511" ixz="0.00004844" iyy="0.00090651" iyz="0.0000138" izz="0.00084392" />
    </inertial>
  </link>

  <joint name="Shoulder_Z_R" type="fixed">
    <origin xyz="0 -0.1725 0.35275" />
    <parent link="TORSO" />
    <child link="SCAPULA_R" />
    <axis xyz="0 0 -1" />
    <limit lower="-0.366" upper="0.366" effort="100" velocity="4.1" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="SHOULDER_R">
    <inertial>
      <origin xyz="-0.0030034 0.022918 0.00033814" />
      <mass value="0.95868" />
      <inertia ixx="0.00071081" ixy="-0.00006653" ixz="1.371E-06" iyy="0.00069481" iyz="0.00000687" izz="0.00077233" />
    </inertial>
  </link>

  <joint name="Shoulder_X_R" type="fixed">
    <origin xyz="0.05725 0 0" />
    <parent link="SCAPULA_R" />
    <child link="SHOULDER_R" />
    <axis xyz="-1 0 0" />
    <limit lower="-0.366" upper="0.366" effort="100" velocity="4.1" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="UPPERARM_R">
    <inertial>
      <origin xyz="-0.0063123 0.020504 -0.048583" />
      <mass value="1.7239" />
      <inertia ixx="0.01622246" ixy="-0.00031829" ixz="-0.00100646" iyy="0.01499852" iyz="-0.00172217" izz="0.00352944" />
    </inertial>
    <collision>
      <origin xyz="-0.01 -0.005 -0.13" />
      <geometry>
        <box size="0.05 0.05 0.26" />
      </geometry>
    </collision> 
    <collision>
      <origin xyz="0 -0.01 0" rpy="1.57 0 0" />
      <geometry>
        <cylinder length="0.06" radius="0.05"/>
      </geometry>
    </collision> 
  </link>

  <joint name="Shoulder_Y_R" type="fixed">
    <origin xyz="0 -0.09525 0" />
    <parent link="SHOULDER_R" />
    <child link="UPPERARM_R" />
    <axis xyz="0 1 0" />
    <limit lower="-1.788" upper="0.714" effort="28" velocity="14.65" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="FOREARM_R">
    <inertial>
      <origin xyz="0.10118 -0.00089188 -0.021779" />
      <mass value="0.37113" />
      <inertia ixx="0.00042911" ixy="0.00003147" ixz="0.00090579" iyy="0.00609032" iyz="-0.00000761" izz="0.00587061" />
    </inertial>
  </link>

  <joint name="Elbow_R" type="fixed">
    <origin xyz="0 0 -0.25" />
    <parent link="UPPERARM_R" />
    <child link="FOREARM_R" />
    <axis xyz="0 1 0" />
    <limit lower="-1.274" upper="0.923" effort="28" velocity="14.65" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="HAND_R">
    <inertial>
      <origin xyz="0.020883 0 -0.00068565" />
      <mass value="0.085665" />
      <inertia ixx="3.7989E-05" ixy="0" ixz="-2E-07" iyy="3.1765E-05" iyz="0" izz="3.1772E-05" />
    </inertial>
    <collision>
      <origin xyz="0.01 0 0" />
      <geometry>
        <sphere radius="0.03"/>
      </geometry>
    </collision>
  </link>

  <joint name="Wrist_R" type="fixed">
    <origin xyz="0.22429 0 -0.0252" />
    <parent link="FOREARM_R" />
    <child link="HAND_R" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="SCAPULA_L">
    <inertial>
      <origin xyz="-0.017301 0.00030058 -0.0027747" />
      <mass value="1.0094" />
      <inertia ixx="0.00072792" ixy="-5.71E-06" ixz="0.0000483" iyy="0.00090637" iyz="0.00001413" izz="0.0008439" />
    </inertial>
  </link>

  <joint name="Shoulder_Z_L" type="fixed">
    <origin xyz="0 0.1725 0.35275" />
    <parent link="TORSO" />
    <child link="SCAPULA_L" />
    <axis xyz="0 0 1" />
    <limit lower="-0.366" upper="0.366" effort="100" velocity="4.1" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="SHOULDER_L">
    <inertial>
      <origin xyz="-0.0030034 -0.022922 0.00031317" />
      <mass value="0.95868" />
      <inertia ixx="0.00071064" ixy="0.00006639" ixz="0.00001402" iyy="0.00069483" iyz="-0.00000745" izz="0.00077215" />
    </inertial>
  </link>

  <joint name="Shoulder_X_L" type="fixed">
    <origin xyz="0.05725 0 0" />
    <parent link="SCAPULA_L" />
    <child link="SHOULDER_L" />
    <axis xyz="1 0 0" />
    <limit lower="-0.366" upper="0.366" effort="100" velocity="4.1" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="UPPERARM_L">
    <inertial>
      <origin xyz="-0.0056932 -0.020527 -0.048691" />
      <mass value="1.7224" />
      <inertia ixx="0.01539894" ixy="-1.954E-05" ixz="-0.00132865" iyy="0.01452480" iyz="0.00199437" izz="0.00387488" />
    </inertial>
    <collision>
      <origin xyz="-0.01 0.005 -0.13" />
      <geometry>
        <box size="0.05 0.05 0.26" />
      </geometry>
    </collision> 
    <collision>
      <origin xyz="0 0.01 0" rpy="1.57 0 0" />
      <geometry>
        <cylinder length="0.06" radius="0.05"/>
      </geometry>
    </collision> 
  </link> 

  <joint name="Shoulder_Y_L" type="fixed">
    <origin xyz="0 0.09525 0" />
    <parent link="SHOULDER_L" />
    <child link="UPPERARM_L" />
    <axis xyz="0 1 0" />
    <limit lower="-1.788" upper="0.714" effort="28" velocity="14.65" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="FOREARM_L">
    <inertial>
      <origin xyz="0.10119 0.00088935 -0.02178" />
      <mass value="0.37117" />
      <inertia ixx="0.00025279" ixy="0.00000211" ixz="8.779E-05" iyy="0.00211374" iyz="4.4E-07" izz="0.00206977" />
    </inertial>
  </link>

  <joint name="Elbow_L" type="fixed">
    <origin xyz="0 0 -0.25" />
    <parent link="UPPERARM_L" />
    <child link="FOREARM_L" />
    <axis xyz="0 1 0" />
    <limit lower="-1.274" upper="0.923" effort="28" velocity="14.65" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="HAND_L">
    <inertial>
      <origin xyz="0.021882 4.6532E-07 -0.00071846" />
      <mass value="0.085665" />
      <inertia ixx="3.7989E-05" ixy="0" ixz="-2E-07" iyy="3.1765E-05" iyz="0" izz="3.1772E-05" />
    </inertial>
    <collision>
      <origin xyz="0.01 0 0" />
      <geometry>
        <sphere radius="0.03"/>
      </geometry>
    </collision>
  </link>

  <joint name="Wrist_L" type="fixed">
    <origin xyz="0.2243 0 -0.02505" />
    <parent link="FOREARM_L" />
    <child link="HAND_L" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="ILIUM_R">
    <inertial>
      <origin xyz="-0.075151 -0.029746 0.011661" />
      <mass value="1.6695" />
      <inertia ixx="0.0031277" ixy="-0.00030585" ixz="-0.00138371" iyy="0.00641746" iyz="-0.00027709" izz="0.00540224" />
    </inertial>
    <collision>
      <origin xyz="-0.129 -0.032 0" rpy="0 1.57 0" />
      <geometry>
        <cylinder length="0.02" radius="0.046"/>
      </geometry>
    </collision>
  </link>

  <joint name="Hip_Z_R" type="revolute">
    <origin xyz="0.00010001 -0.045 -0.15049" />
    <parent link="SACRUM" />
    <child link="ILIUM_R" />
    <axis xyz="0 0 -1" />
    <limit lower="-0.174" upper="0.174" effort="84" velocity="7.85" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="ISCHIUM_R">
    <inertial>
      <origin xyz="-0.0061454 0.0083018 -0.00041435" />
      <mass value="1.489" />
      <inertia ixx="0.00123482" ixy="-8.78E-05" ixz="-0.00003823" iyy="0.00216773" iyz="-7.68E-06" izz="0.00170290" />
    </inertial>
  </link>

  <joint name="Hip_X_R" type="revolute">
    <origin xyz="0 -0.0325 0" />
    <parent link="ILIUM_R" />
    <child link="ISCHIUM_R" />
    <axis xyz="-1 0 0" />
    <limit lower="-0.349" upper="0.349" effort="84" velocity="7.85" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="THIGH_R">
    <inertial>
      <origin xyz="0.0047566 -0.027902 -0.039381" />
      <mass value="3.5319" />
      <inertia ixx="0.02861456" ixy="-0.00013987" ixz="0.00177396" iyy="0.02934292" iyz="0.00138919" izz="0.00585688" />
    </inertial>
    <collision>
      <origin xyz="0 -0.02 -0.132" />
      <geometry>
        <cylinder length="0.30" radius="0.05"/>
      </geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.04 -0.01" rpy="1.57 0 0" />
      <geometry>
        <cylinder length="0.10" radius="0.066"/>
      </geometry>
    </collision>
  </link>

  <joint name="Hip_Y_R" type="revolute">
    <origin xyz="0 -0.0432 0" />
    <parent link="ISCHIUM_R" />
    <child link="THIGH_R" />
    <axis xyz="0 1 0" />
    <limit lower="-2.207" upper="0.462" effort="84" velocity="7.85" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="SHANK_R">
    <inertial>
      <origin xyz="0.010628 -0.0095812 -0.051247" />
      <mass value="2.7397" />
      <inertia ixx="0.01492817" ixy="-0.00027923" ixz="0.00061306" iyy="0.01461087" iyz="0.00072764" izz="0.00321124" />
    </inertial>
    <collision>
      <origin xyz="0.02 0 -0.16" rpy="0 0.3 0" />
      <geometry>
        <cylinder length="0.18" radius="0.02"/>
      </geometry>
    </collision>
    <collision>
      <origin xyz="0.05 0 -0.04" rpy="0 1.57 0" />
      <geometry>
        <cylinder length="0.05" radius="0.036"/>
      </geometry>
    </collision>
    <collision>
      <origin xyz="0.05 0 -0.06" rpy="0 1.57 0" />
      <geometry>
        <cylinder length="0.05" radius="0.036"/>
      </geometry>
    </collision>
  </link>

  <joint name="Knee_R" type="revolute">
    <origin xyz="0 0 -0.3" />
    <parent link="THIGH_R" />
    <child link="SHANK_R" />
    <axis xyz="0 1 0" />
    <limit lower="0.071" upper="2.617" effort="180" velocity="12" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="ASTRAGALUS_R">
    <inertial>
      <origin xyz="-0.014376 -3.454E-05 0.0057672" />
      <mass value="0.068615" />
      <inertia ixx="8.86E-06" ixy="-2E-08" ixz="5.49E-07" iyy="0.00002951" iyz="4E-08" izz="0.00002574" />
    </inertial>
  </link>

  <joint name="Ankle_Y_R" type="revolute">
    <origin xyz="0 0 -0.3" />
    <parent link="SHANK_R" />
    <child link="ASTRAGALUS_R" />
    <axis xyz="0 1 0" />
    <limit lower="-1.134" upper="0.261" effort="28" velocity="14.65" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="FOOT_R">
    <inertial>
      <origin xyz="-5.1084E-10 -0.0010736 -0.024732" />
      <mass value="0.23297" />
      <inertia ixx="0.00010981" ixy="-2.5096E-10" ixz="8.0022E-13" iyy="0.00058824" iyz="3.92E-06" izz="0.00065893" />
    </inertial>
  </link>

  <joint name="Ankle_X_R" type="revolute">
    <parent link="ASTRAGALUS_R" />
    <child link="FOOT_R" />
    <axis xyz="-1 0 0" />
    <limit lower="-0.222" upper="0.222" effort="28" velocity="14.65" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="TIPTOE_R">
    <inertial>
      <origin xyz="0.001 0.001 -0.0052715" />
      <mass value="0.19293" />
      <inertia ixx="0.00012184" ixy="0" ixz="0" iyy="0.00079695" iyz="0" izz="0.00090791" />
    </inertial>
    <collision>
      <origin xyz="0 0 0.005"/>
      <geometry>
        <box size="0.18 0.08 0.01"/>
      </geometry>
    </collision>
  </link>

  <joint name="Tiptoe_Z_R" type="fixed">
    <origin xyz="0 0 -0.031" />
    <parent link="FOOT_R" />
    <child link="TIPTOE_R" />
  </joint>

  <link name="ILIUM_L">
    <inertial>
      <origin xyz="-0.075166 0.029681 0.011765" />
      <mass value="1.6675" />
      <inertia ixx="0.00312613" ixy="0.0003" ixz="-0.0013813" iyy="0.00641573" iyz="0.00027496" izz="0.00540253" />
    </inertial>
    <collision>
      <origin xyz="-0.129 0.032 0" rpy="0 1.57 0" />
      <geometry>
        <cylinder length="0.02" radius="0.046"/>
      </geometry>
    </collision>
  </link>

  <joint name="Hip_Z_L" type="revolute">
    <origin xyz="0.00010001 0.045 -0.15049" />
    <parent link="SACRUM" />
    <child link="ILIUM_L" />
    <axis xyz="0 0 1" />
    <limit lower="-0.174" upper="0.174" effort="84" velocity="7.85" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="ISCHIUM_L">
    <inertial>
      <origin xyz="-0.0061396 -0.0083018 -0.00049822" />
      <mass value="1.489" />
      <inertia ixx="0.00123473" ixy="0.00008691" ixz="-0.00003659" iyy="0.00216555" iyz="0.00000356" izz="0.00170081" />
    </inertial>
  </link>

  <joint name="Hip_X_L" type="revolute">
    <origin xyz="0 0.0325 0" />
    <parent link="ILIUM_L" />
    <child link="ISCHIUM_L" />
    <axis xyz="1 0 0" />
    <limit lower="-0.349" upper="0.349" effort="84" velocity="7.85" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="THIGH_L">
    <inertial>
      <origin xyz="0.0048204 0.029872 -0.039658" />
      <mass value="3.5416" />
      <inertia ixx="0.02873630" ixy="0.00014184" ixz="0.00179307" iyy="0.02945913" iyz="-0.00141552" izz="0.00587297" />
    </inertial>
    <collision>
      <origin xyz="0 0.02 -0.132" />
      <geometry>
        <cylinder length="0.30" radius="0.05"/>
      </geometry>
    </collision>
    <collision>
      <origin xyz="0 0.04 -0.01" rpy="1.57 0 0" />
      <geometry>
        <cylinder length="0.10" radius="0.066"/>
      </geometry>
    </collision>
  </link>

  <joint name="Hip_Y_L" type="revolute">
    <origin xyz="0 0.0412 0" />
    <parent link="ISCHIUM_L" />
    <child link="THIGH_L" />
    <axis xyz="0 1 0" />
    <limit lower="-2.207" upper="0.462" effort="84" velocity="7.85" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="SHANK_L">
    <inertial>
      <origin xyz="0.010866 0.0095055 -0.052181" />
      <mass value="2.7463" />
      <inertia ixx="0.01498291" ixy="0.0002868" ixz="0.00062657" iyy="0.01462625" iyz="-0.00072343" izz="0.00332056" />
    </inertial>
    <collision>
      <origin xyz="0.02 0 -0.16" rpy="0 0.3 0" />
      <geometry>
        <cylinder length="0.18" radius="0.02"/>
      </geometry>
    </collision>
    <collision>
      <origin xyz="0.05 0 -0.04" rpy="0 1.57 0" />
      <geometry>
        <cylinder length="0.05" radius="0.036"/>
      </geometry>
    </collision>
    <collision>
      <origin xyz="0.05 0 -0.06" rpy="0 1.57 0" />
      <geometry>
        <cylinder length="0.05" radius="0.036"/>
      </geometry>
    </collision>
  </link>

  <joint name="Knee_L" type="revolute">
    <origin xyz="0 0 -0.3" />
    <parent link="THIGH_L" />
    <child link="SHANK_L" />
    <axis xyz="0 1 0" />
    <limit lower="0.071" upper="2.617" effort="180" velocity="12" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="ASTRAGALUS_L">
    <inertial>
      <origin xyz="-0.014376 -3.4496E-05 0.0057671" />
      <mass value="0.068615" />
      <inertia ixx="8.86E-06" ixy="-2E-08" ixz="5.49E-06" iyy="0.00002951" iyz="4E-08" izz="0.00002574" />
    </inertial>
  </link>

  <joint name="Ankle_Y_L" type="revolute">
    <origin xyz="0 0 -0.3" />
    <parent link="SHANK_L" />
    <child link="ASTRAGALUS_L" />
    <axis xyz="0 1 0" />
    <limit lower="-1.134" upper="0.261" effort="28" velocity="14.65" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="FOOT_L">
    <inertial>
      <origin xyz="1.1755E-08 0.0010736 -0.024732" />
      <mass value="0.23297" />
      <inertia ixx="0.00010981" ixy="-2.5096E-10" ixz="-8.0022E-13" iyy="0.00058824" iyz="-3.9216E-06" izz="0.00065893" />
    </inertial>
  </link>

  <joint name="Ankle_X_L" type="revolute">
    <parent link="ASTRAGALUS_L" />
    <child link="FOOT_L" />
    <axis xyz="1 0 0" />
    <limit lower="-0.222" upper="0.222" effort="28" velocity="14.65" />
    <dynamics damping="0" friction="0" />
  </joint>

  <link name="TIPTOE_L">
    <inertial>
      <origin xyz="0 0 -0.0052715" />
      <mass value="0.19293" />
      <inertia ixx="0.00012184" ixy="0" ixz="0" iyy="0.00079695" iyz="0" izz="0.00090791" />
    </inertial>
    <collision>
      <origin xyz="0 0 0.005"/>
      <geometry>
        <box size="0.18 0.08 0.01"/>
      </geometry>
    </collision>
  </link>

  <joint name="Tiptoe_Z_L" type="fixed">
    <origin xyz="0 0 -0.031" />
    <parent link="FOOT_L" />
    <child link="TIPTOE_L" />
  </joint>
</robot>
