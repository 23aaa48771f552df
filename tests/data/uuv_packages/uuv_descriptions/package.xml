<?xml version="1.0"?>
<package format="2">
  <name>uuv_descriptions</name>
  <version>0.0.0</version>
  <description>test package for eelume import-uuv</description>
  <maintainer email="none@example.com">the eelume-tpic developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
