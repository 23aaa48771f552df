<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:include filename="$(find uuv_descriptions)/urdf/common.urdf.xacro"/>
  <xacro:include filename="$(find uuv_sensor_ros_plugins)/urdf/sensor_snippets.xacro"/>
  <xacro:include filename="$(find uuv_gazebo_ros_plugins)/urdf/thruster_snippets.xacro"/>

  <xacro:property name="visual_mesh_file" value="file://$(find uuv_descriptions)/meshes/testrov.dae"/>
  <!-- Mass, see p.28 in Berg2012 -->
  <xacro:property name="mass" value="1862.87"/>

  <xacro:macro name="testrov_base" params="namespace *gazebo inertial_reference_frame">
    <link name="${namespace}/base_link">
      <inertial>
        <mass value="${mass}"/>
        <origin xyz="0 0 0"/>
        <inertia ixx="525.39" ixy="1.44" ixz="33.41" iyy="794.20" iyz="2.6" izz="691.23"/>
      </inertial>
      <visual>
        <origin xyz="0 0 0" rpy="0 0 0"/>
        <geometry><mesh filename="${visual_mesh_file}" scale="1 1 1"/></geometry>
      </visual>
      <collision>
        <origin xyz="0 0 -0.75" rpy="0 0 0"/>
        <geometry><box size="2.56 1.50 0.10"/></geometry>
      </collision>
    </link>

    <xacro:insert_block name="gazebo"/>

    <!-- optional: a test plugin, left commented out as upstream does
    <gazebo>
      <plugin name="${namespace}_test_plugin" filename="libuuv_accelerations_test_plugin.so">
        <link_name>${namespace}/base_link</link_name>
      </plugin>
    </gazebo> -->

    <xacro:include filename="$(find uuv_descriptions)/urdf/testrov_actuators.xacro"/>
    <xacro:include filename="$(find uuv_descriptions)/urdf/testrov_sensors.xacro"/>
  </xacro:macro>
</robot>
