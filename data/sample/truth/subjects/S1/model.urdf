<?xml version='1.0' encoding='utf-8'?>
<robot name="synthetic_subject_S1">
  <link name="palm"/>
  <link name="thumb_TR"/>
  <link name="thumb_metacarpal"/>
  <link name="thumb_proximal"/>
  <link name="thumb_distal"/>
  <link name="index_IA"/>
  <link name="index_proximal"/>
  <link name="index_middle"/>
  <link name="index_distal"/>
  <link name="middle_proximal"/>
  <link name="middle_middle"/>
  <link name="middle_distal"/>
  <link name="ring_RA"/>
  <link name="ring_proximal"/>
  <link name="ring_middle"/>
  <link name="ring_distal"/>
  <link name="little_LA"/>
  <link name="little_proximal"/>
  <link name="little_middle"/>
  <link name="little_distal"/>
  <joint name="TR" type="revolute">
    <parent link="palm"/>
    <child link="thumb_TR"/>
    <origin xyz="0.018756411818 0.020632052999 -0.009378205909" rpy="0.0 -0.0 0.0"/>
    <axis xyz="-1.0 0.0 0.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.261799387799" upper="1.308996938996"/>
  </joint>
  <joint name="TA" type="revolute">
    <parent link="thumb_TR"/>
    <child link="thumb_metacarpal"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.3490658503988659 0.7853981633974483"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.436332312999" upper="0.872664625997"/>
  </joint>
  <joint name="TM" type="revolute">
    <parent link="thumb_metacarpal"/>
    <child link="thumb_proximal"/>
    <origin xyz="0.048296684926 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 0.0 -1.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.349065850399" upper="1.396263401595"/>
  </joint>
  <joint name="TI" type="revolute">
    <parent link="thumb_proximal"/>
    <child link="thumb_distal"/>
    <origin xyz="0.031612972734 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 0.0 -1.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.349065850399" upper="1.570796326795"/>
  </joint>
  <joint name="IA" type="revolute">
    <parent link="palm"/>
    <child link="index_IA"/>
    <origin xyz="0.064979885141 0.022627363486 0.0" rpy="0.0 -0.0 0.08726646259971647"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.436332312999" upper="0.436332312999"/>
  </joint>
  <joint name="IM" type="revolute">
    <parent link="index_IA"/>
    <child link="index_proximal"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.523598775598" upper="1.658062789395"/>
  </joint>
  <joint name="IP" type="revolute">
    <parent link="index_proximal"/>
    <child link="index_middle"/>
    <origin xyz="0.044209638419 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.174532925199" upper="1.919862177194"/>
  </joint>
  <joint name="index_distal_fixed" type="fixed">
    <parent link="index_middle"/>
    <child link="index_distal"/>
    <origin xyz="0.023815539515 0.0 0.0" rpy="0.0 0.0 0.0"/>
  </joint>
  <joint name="MM" type="revolute">
    <parent link="palm"/>
    <child link="middle_proximal"/>
    <origin xyz="0.069361166566 0.00298584445 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.523598775598" upper="1.658062789395"/>
  </joint>
  <joint name="MP" type="revolute">
    <parent link="middle_proximal"/>
    <child link="middle_middle"/>
    <origin xyz="0.045697373212 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.174532925199" upper="1.919862177194"/>
  </joint>
  <joint name="middle_distal_fixed" type="fixed">
    <parent link="middle_middle"/>
    <child link="middle_distal"/>
    <origin xyz="0.028868032582 0.0 0.0" rpy="0.0 0.0 0.0"/>
  </joint>
  <joint name="RA" type="revolute">
    <parent link="palm"/>
    <child link="ring_RA"/>
    <origin xyz="0.055315801339 -0.01359778794 0.0" rpy="0.0 -0.0 -0.08726646259971647"/>
    <axis xyz="0.0 0.0 -1.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.436332312999" upper="0.436332312999"/>
  </joint>
  <joint name="RM" type="revolute">
    <parent link="ring_RA"/>
    <child link="ring_proximal"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.523598775598" upper="1.658062789395"/>
  </joint>
  <joint name="RP" type="revolute">
    <parent link="ring_proximal"/>
    <child link="ring_middle"/>
    <origin xyz="0.042483463079 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.174532925199" upper="1.919862177194"/>
  </joint>
  <joint name="ring_distal_fixed" type="fixed">
    <parent link="ring_middle"/>
    <child link="ring_distal"/>
    <origin xyz="0.030928863471 0.0 0.0" rpy="0.0 0.0 0.0"/>
  </joint>
  <joint name="LA" type="revolute">
    <parent link="palm"/>
    <child link="little_LA"/>
    <origin xyz="0.044053209154 -0.029928763616 0.0" rpy="0.0 -0.0 -0.20943951023931953"/>
    <axis xyz="0.0 0.0 -1.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.436332312999" upper="0.610865238198"/>
  </joint>
  <joint name="LM" type="revolute">
    <parent link="little_LA"/>
    <child link="little_proximal"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.523598775598" upper="1.658062789395"/>
  </joint>
  <joint name="LP" type="revolute">
    <parent link="little_proximal"/>
    <child link="little_middle"/>
    <origin xyz="0.037074208928 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="1.0" velocity="10.0" lower="-0.174532925199" upper="1.919862177194"/>
  </joint>
  <joint name="little_distal_fixed" type="fixed">
    <parent link="little_middle"/>
    <child link="little_distal"/>
    <origin xyz="0.02147761735 0.0 0.0" rpy="0.0 0.0 0.0"/>
  </joint>
</robot>
