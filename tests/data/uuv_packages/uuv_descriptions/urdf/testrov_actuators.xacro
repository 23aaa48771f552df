<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:property name="prop_mesh_file" value="file://$(find uuv_descriptions)/meshes/prop.dae"/>

  <!-- Thruster joint and link snippet: no thrustMin / thrustMax, as upstream -->
  <xacro:macro name="thruster_macro" params="namespace thruster_id *origin">
    <xacro:thruster_module_first_order_basic_fcn_macro
      namespace="${namespace}" thruster_id="${thruster_id}" mesh_filename="${prop_mesh_file}"
      dyn_time_constant="0.05" rotor_constant="0.00031">
      <xacro:insert_block name="origin"/>
    </xacro:thruster_module_first_order_basic_fcn_macro>
  </xacro:macro>

  <xacro:thruster_macro namespace="${namespace}" thruster_id="0">
    <origin xyz="0.9 0.6 0.0" rpy="0 0 ${45*d2r}"/>
  </xacro:thruster_macro>
  <xacro:thruster_macro namespace="${namespace}" thruster_id="1">
    <origin xyz="0.9 -0.6 0.0" rpy="0 0 ${-45*d2r}"/>
  </xacro:thruster_macro>
  <xacro:thruster_macro namespace="${namespace}" thruster_id="2">
    <origin xyz="-0.9 0.6 0.0" rpy="0 0 ${135*d2r}"/>
  </xacro:thruster_macro>
  <xacro:thruster_macro namespace="${namespace}" thruster_id="3">
    <origin xyz="-0.9 -0.6 0.0" rpy="0 0 ${-135*d2r}"/>
  </xacro:thruster_macro>
  <xacro:thruster_macro namespace="${namespace}" thruster_id="4">
    <origin xyz="0.9 0.6 0.3" rpy="0 ${-90*d2r} 0"/>
  </xacro:thruster_macro>
  <xacro:thruster_macro namespace="${namespace}" thruster_id="5">
    <origin xyz="0.9 -0.6 0.3" rpy="0 ${-90*d2r} 0"/>
  </xacro:thruster_macro>
  <xacro:thruster_macro namespace="${namespace}" thruster_id="6">
    <origin xyz="-0.9 0.6 0.3" rpy="0 ${-90*d2r} 0"/>
  </xacro:thruster_macro>
  <xacro:thruster_macro namespace="${namespace}" thruster_id="7">
    <origin xyz="-0.9 -0.6 0.3" rpy="0 ${-90*d2r} 0"/>
  </xacro:thruster_macro>
</robot>
