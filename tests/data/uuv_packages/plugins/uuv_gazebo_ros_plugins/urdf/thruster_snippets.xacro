<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <!-- Rotor dynamics: first order -->
  <xacro:macro name="rotor_dyn_first_order_macro" params="time_constant">
    <dynamics>
      <type>FirstOrder</type>
      <timeConstant>${time_constant}</timeConstant>
    </dynamics>
  </xacro:macro>

  <!-- Conversion: thrust = rotorConstant * x * abs(x) -->
  <xacro:macro name="thruster_cf_basic_macro" params="rotor_constant">
    <conversion>
      <type>Basic</type>
      <rotorConstant>${rotor_constant}</rotorConstant>
    </conversion>
  </xacro:macro>

  <xacro:macro name="generic_thruster_macro"
    params="namespace thruster_id *origin mesh_filename *dynamics *conversion">
    <joint name="${namespace}/thruster_${thruster_id}_joint" type="continuous">
      <xacro:insert_block name="origin"/>
      <axis xyz="1 0 0"/>
      <parent link="${namespace}/base_link"/>
      <child link="${namespace}/thruster_${thruster_id}"/>
    </joint>
    <link name="${namespace}/thruster_${thruster_id}">
      <xacro:box_inertial x="0" y="0" z="0" mass="0.001">
        <origin xyz="0 0 0" rpy="0 0 0"/>
      </xacro:box_inertial>
      <visual>
        <origin rpy="0 0 0" xyz="0 0 0"/>
        <geometry><mesh filename="${mesh_filename}" scale="1 1 1"/></geometry>
      </visual>
      <collision>
        <!-- gazebo needs a collision volume or it ignores the pose of the joint -->
        <geometry><cylinder length="0.000001" radius="0.000001"/></geometry>
        <origin xyz="0 0 0" rpy="0 0 0"/>
      </collision>
    </link>
    <gazebo>
      <plugin name="${namespace}_${thruster_id}_thruster_model" filename="libuuv_thruster_ros_plugin.so">
        <linkName>${namespace}/thruster_${thruster_id}</linkName>
        <jointName>${namespace}/thruster_${thruster_id}_joint</jointName>
        <thrusterID>${thruster_id}</thrusterID>
        <xacro:insert_block name="dynamics"/>
        <xacro:insert_block name="conversion"/>
      </plugin>
    </gazebo>
    <gazebo reference="${namespace}/thruster_${thruster_id}">
      <selfCollide>false</selfCollide>
    </gazebo>
  </xacro:macro>

  <xacro:macro name="thruster_module_first_order_basic_fcn_macro"
    params="namespace thruster_id *origin mesh_filename dyn_time_constant rotor_constant">
    <xacro:generic_thruster_macro
      namespace="${namespace}" thruster_id="${thruster_id}" mesh_filename="${mesh_filename}">
      <xacro:insert_block name="origin"/>
      <xacro:rotor_dyn_first_order_macro time_constant="${dyn_time_constant}"/>
      <xacro:thruster_cf_basic_macro rotor_constant="${rotor_constant}"/>
    </xacro:generic_thruster_macro>
  </xacro:macro>

  <xacro:macro name="default_joint_state_publisher" params="namespace update_rate">
    <gazebo>
      <plugin name="${namespace}_joint_state_publisher" filename="libuuv_joint_state_publisher.so">
        <robotNamespace>${namespace}</robotNamespace>
        <updateRate>${update_rate}</updateRate>
      </plugin>
    </gazebo>
  </xacro:macro>
</robot>
