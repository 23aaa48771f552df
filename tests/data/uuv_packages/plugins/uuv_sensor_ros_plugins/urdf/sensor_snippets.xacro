<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <!-- Sensors are mounted on revolute joints with a zero range, as upstream.
       A sensor link is named ${namespace}/NAME_link. -->
  <xacro:macro name="sensor_mount" params="namespace name parent_link mass moment *origin">
    <link name="${namespace}/${name}_link">
      <inertial>
        <inertia ixx="${moment}" ixy="0.0" ixz="0.0" iyy="${moment}" iyz="0.0" izz="${moment}"/>
        <mass value="${mass}"/>  <!-- [kg] -->
        <origin xyz="0 0 0" rpy="0 0 0"/>
      </inertial>
    </link>
    <joint name="${namespace}/${name}_joint" type="revolute">
      <xacro:insert_block name="origin"/>
      <parent link="${parent_link}"/>
      <child link="${namespace}/${name}_link"/>
      <limit upper="0" lower="0" effort="0" velocity="0"/>
      <axis xyz="1 0 0"/>
    </joint>
  </xacro:macro>

  <xacro:macro name="default_pressure" params="namespace parent_link *origin">
    <xacro:sensor_mount namespace="${namespace}" name="pressure" parent_link="${parent_link}"
      mass="0.015" moment="0.00001">
      <xacro:insert_block name="origin"/>
    </xacro:sensor_mount>
    <gazebo>
      <plugin filename="libuuv_gazebo_ros_subsea_pressure_plugin.so" name="libuuv_gazebo_subseapressure_plugin">
        <robot_namespace>${namespace}</robot_namespace> <!-- (string, required) -->
        <link_name>${namespace}/pressure_link</link_name>
        <saturation>30000</saturation> <!-- measurement range [kPa] -->
      </plugin>
    </gazebo>
  </xacro:macro>

  <xacro:macro name="default_imu" params="namespace parent_link *origin">
    <xacro:sensor_mount namespace="${namespace}" name="imu" parent_link="${parent_link}"
      mass="0.015" moment="0.00001">
      <xacro:insert_block name="origin"/>
    </xacro:sensor_mount>
    <gazebo>
      <plugin filename="libuuv_gazebo_ros_imu_plugin.so" name="libuuv_imu_plugin">
        <link_name>${namespace}/imu_link</link_name>
      </plugin>
    </gazebo>
  </xacro:macro>

  <xacro:macro name="default_dvl" params="namespace parent_link *origin">
    <xacro:sensor_mount namespace="${namespace}" name="dvl" parent_link="${parent_link}"
      mass="0.001" moment="0.000000017">
      <xacro:insert_block name="origin"/>
    </xacro:sensor_mount>
    <gazebo>
      <plugin filename="libuuv_gazebo_ros_dvl_plugin.so" name="libuuv_dvl_plugin">
        <link_name>${namespace}/dvl_link</link_name>
      </plugin>
    </gazebo>
  </xacro:macro>
</robot>
