<?xml version="1.0"?>
<!-- A RexROV-like vehicle in uuv_simulator's layout: robots/ includes the macros of urdf/ -->
<robot name="testrov" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:arg name="debug" default="0"/>
  <xacro:arg name="namespace" default="testrov"/>
  <xacro:arg name="inertial_reference_frame" default="world"/>

  <!-- Include the vehicle macro file -->
  <xacro:include filename="$(find uuv_descriptions)/urdf/testrov_base.xacro"/>
  <xacro:include filename="$(find uuv_descriptions)/urdf/testrov.gazebo.xacro"/>

  <xacro:testrov_base
    namespace="$(arg namespace)"
    inertial_reference_frame="$(arg inertial_reference_frame)">
    <!-- The underwater object plugin is given as an input block parameter -->
    <gazebo>
      <plugin name="uuv_plugin" filename="libuuv_underwater_object_ros_plugin.so">
        <fluid_density>1028.0</fluid_density>
        <flow_velocity_topic>hydrodynamics/current_velocity</flow_velocity_topic>
        <debug>$(arg debug)</debug>
        <xacro:testrov_hydro_model namespace="$(arg namespace)"/>
      </plugin>
    </gazebo>
  </xacro:testrov_base>

  <xacro:default_joint_state_publisher namespace="$(arg namespace)" update_rate="50"/>
</robot>
