<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <!-- Conversion factor: radian = d2r*degrees -->
  <xacro:property name="d2r" value="0.017453292519943295"/>
  <material name="grey"><color rgba="0.7 0.7 0.7 1.0"/></material>
  <!-- Macro for the inertial properties of a box: x = y = z = 0 gives a point mass -->
  <xacro:macro name="box_inertial" params="x y z mass *origin">
    <inertial>
      <mass value="${mass}"/>
      <xacro:insert_block name="origin"/>
      <inertia ixx="${0.0833333 * mass * (y*y + z*z)}" ixy="0.0" ixz="0.0"
               iyy="${0.0833333 * mass * (x*x + z*z)}" iyz="0.0"
               izz="${0.0833333 * mass * (x*x + y*y)}"/>
    </inertial>
  </xacro:macro>
</robot>
