<?xml version="1.0"?>
<!-- A RexROV-like description written in uuv_simulator's format for the tests of
     eelume import-uuv. Hydrodynamics: the RexROV numbers published with uuv_simulator / DAVE
     (Berg 2012: added mass p. 28, damping pp. 30-31, volume p. 31, CoB 0.3 m); rigid body:
     the RexROV's mass and inertia (Berg 2012). Thruster layout and limits: test values. -->
<robot name="rexrov">
  <link name="rexrov/base_link">
    <inertial>
      <mass value="1862.87"/>
      <origin xyz="0 0 0"/>
      <inertia ixx="525.39" ixy="1.44" ixz="33.41" iyy="794.20" iyz="2.60" izz="691.23"/>
    </inertial>
  </link>
  <link name="rexrov/thruster_0"/>
  <joint name="rexrov/thruster_0_joint" type="fixed">
    <parent link="rexrov/base_link"/>
    <child link="rexrov/thruster_0"/>
    <origin xyz="0.9 0.6 0.0" rpy="0 0 0.7853981633974483"/>
    <axis xyz="1 0 0"/>
  </joint>
  <link name="rexrov/thruster_1"/>
  <joint name="rexrov/thruster_1_joint" type="fixed">
    <parent link="rexrov/base_link"/>
    <child link="rexrov/thruster_1"/>
    <origin xyz="0.9 -0.6 0.0" rpy="0 0 -0.7853981633974483"/>
    <axis xyz="1 0 0"/>
  </joint>
  <link name="rexrov/thruster_2"/>
  <joint name="rexrov/thruster_2_joint" type="fixed">
    <parent link="rexrov/base_link"/>
    <child link="rexrov/thruster_2"/>
    <origin xyz="-0.9 0.6 0.0" rpy="0 0 2.356194490192345"/>
    <axis xyz="1 0 0"/>
  </joint>
  <link name="rexrov/thruster_3"/>
  <joint name="rexrov/thruster_3_joint" type="fixed">
    <parent link="rexrov/base_link"/>
    <child link="rexrov/thruster_3"/>
    <origin xyz="-0.9 -0.6 0.0" rpy="0 0 -2.356194490192345"/>
    <axis xyz="1 0 0"/>
  </joint>
  <link name="rexrov/thruster_4"/>
  <joint name="rexrov/thruster_4_joint" type="fixed">
    <parent link="rexrov/base_link"/>
    <child link="rexrov/thruster_4"/>
    <origin xyz="0.9 0.6 0.3" rpy="0 -1.5707963267948966 0"/>
    <axis xyz="1 0 0"/>
  </joint>
  <link name="rexrov/thruster_5"/>
  <joint name="rexrov/thruster_5_joint" type="fixed">
    <parent link="rexrov/base_link"/>
    <child link="rexrov/thruster_5"/>
    <origin xyz="0.9 -0.6 0.3" rpy="0 -1.5707963267948966 0"/>
    <axis xyz="1 0 0"/>
  </joint>
  <link name="rexrov/thruster_6"/>
  <joint name="rexrov/thruster_6_joint" type="fixed">
    <parent link="rexrov/base_link"/>
    <child link="rexrov/thruster_6"/>
    <origin xyz="-0.9 0.6 0.3" rpy="0 -1.5707963267948966 0"/>
    <axis xyz="1 0 0"/>
  </joint>
  <link name="rexrov/thruster_7"/>
  <joint name="rexrov/thruster_7_joint" type="fixed">
    <parent link="rexrov/base_link"/>
    <child link="rexrov/thruster_7"/>
    <origin xyz="-0.9 -0.6 0.3" rpy="0 -1.5707963267948966 0"/>
    <axis xyz="1 0 0"/>
  </joint>
  <gazebo>
    <plugin name="uuv_plugin" filename="libuuv_underwater_object_ros_plugin.so">
      <fluid_density>1028.0</fluid_density>
      <flow_velocity_topic>hydrodynamics/current_velocity</flow_velocity_topic>
      <debug>0</debug>
      <link name="rexrov/base_link">
        <neutrally_buoyant>0</neutrally_buoyant>
        <volume>1.83826</volume>
        <box>
          <width>1.5</width>
          <length>2.6</length>
          <height>1.6</height>
        </box>
        <center_of_buoyancy>0.0 0.0 0.3</center_of_buoyancy>
        <hydrodynamic_model>
          <type>fossen</type>
          <added_mass>
             779.79 -6.8773 -103.32  8.5426 -165.54 -7.8033
            -6.8773    1222   51.29  409.44 -5.8488  62.726
            -103.32   51.29  3659.9  6.1112 -386.42  10.774
             8.5426  409.44  6.1112   534.9 -10.027  21.019
            -165.54 -5.8488 -386.42 -10.027  842.69 -1.1162
            -7.8033  62.726  10.775  21.019 -1.1162  224.32
          </added_mass>
          <linear_damping>-74.82 -69.48 -728.4 -268.8 -309.77 -105</linear_damping>
          <quadratic_damping>-748.22 -992.53 -1821.01 -672 -774.44 -523.27</quadratic_damping>
        </hydrodynamic_model>
      </link>
    </plugin>
  </gazebo>
  <gazebo>
    <plugin name="rexrov_thruster_0_model" filename="libuuv_thruster_ros_plugin.so">
      <linkName>rexrov/thruster_0</linkName>
      <jointName>rexrov/thruster_0_joint</jointName>
      <thrusterID>0</thrusterID>
      <gain>1</gain>
      <thrustMin>-240</thrustMin>
      <thrustMax>300</thrustMax>
      <dynamics><type>FirstOrder</type><timeConstant>0.05</timeConstant></dynamics>
    </plugin>
  </gazebo>
  <gazebo>
    <plugin name="rexrov_thruster_1_model" filename="libuuv_thruster_ros_plugin.so">
      <linkName>rexrov/thruster_1</linkName>
      <jointName>rexrov/thruster_1_joint</jointName>
      <thrusterID>1</thrusterID>
      <gain>1</gain>
      <thrustMin>-240</thrustMin>
      <thrustMax>240</thrustMax>
      <dynamics><type>FirstOrder</type><timeConstant>0.05</timeConstant></dynamics>
    </plugin>
  </gazebo>
  <gazebo>
    <plugin name="rexrov_thruster_2_model" filename="libuuv_thruster_ros_plugin.so">
      <linkName>rexrov/thruster_2</linkName>
      <jointName>rexrov/thruster_2_joint</jointName>
      <thrusterID>2</thrusterID>
      <gain>1</gain>
      <thrustMin>-240</thrustMin>
      <thrustMax>240</thrustMax>
      <dynamics><type>FirstOrder</type><timeConstant>0.05</timeConstant></dynamics>
    </plugin>
  </gazebo>
  <gazebo>
    <plugin name="rexrov_thruster_3_model" filename="libuuv_thruster_ros_plugin.so">
      <linkName>rexrov/thruster_3</linkName>
      <jointName>rexrov/thruster_3_joint</jointName>
      <thrusterID>3</thrusterID>
      <gain>1</gain>
      <thrustMin>-240</thrustMin>
      <thrustMax>240</thrustMax>
      <dynamics><type>FirstOrder</type><timeConstant>0.05</timeConstant></dynamics>
    </plugin>
  </gazebo>
  <gazebo>
    <plugin name="rexrov_thruster_4_model" filename="libuuv_thruster_ros_plugin.so">
      <linkName>rexrov/thruster_4</linkName>
      <jointName>rexrov/thruster_4_joint</jointName>
      <thrusterID>4</thrusterID>
      <gain>1</gain>
      <thrustMin>-240</thrustMin>
      <thrustMax>240</thrustMax>
      <dynamics><type>FirstOrder</type><timeConstant>0.05</timeConstant></dynamics>
    </plugin>
  </gazebo>
  <gazebo>
    <plugin name="rexrov_thruster_5_model" filename="libuuv_thruster_ros_plugin.so">
      <linkName>rexrov/thruster_5</linkName>
      <jointName>rexrov/thruster_5_joint</jointName>
      <thrusterID>5</thrusterID>
      <gain>1</gain>
      <thrustMin>-240</thrustMin>
      <thrustMax>240</thrustMax>
      <dynamics><type>FirstOrder</type><timeConstant>0.05</timeConstant></dynamics>
    </plugin>
  </gazebo>
  <gazebo>
    <plugin name="rexrov_thruster_6_model" filename="libuuv_thruster_ros_plugin.so">
      <linkName>rexrov/thruster_6</linkName>
      <jointName>rexrov/thruster_6_joint</jointName>
      <thrusterID>6</thrusterID>
      <gain>1</gain>
      <thrustMin>-240</thrustMin>
      <thrustMax>240</thrustMax>
      <dynamics><type>FirstOrder</type><timeConstant>0.05</timeConstant></dynamics>
    </plugin>
  </gazebo>
  <gazebo>
    <plugin name="rexrov_thruster_7_model" filename="libuuv_thruster_ros_plugin.so">
      <linkName>rexrov/thruster_7</linkName>
      <jointName>rexrov/thruster_7_joint</jointName>
      <thrusterID>7</thrusterID>
      <gain>1</gain>
      <thrustMin>-240</thrustMin>
      <thrustMax>240</thrustMax>
      <dynamics><type>FirstOrder</type><timeConstant>0.05</timeConstant></dynamics>
    </plugin>
  </gazebo>
</robot>
