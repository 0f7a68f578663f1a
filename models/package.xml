<?xml version="1.0"?>
<package format="2">
  <name>dualarm_drake</name>
  <version>0.1.0</version>
  <description>Model files of dualarm_drake: an iiwa 14 and a UR3e authored from their parameter tables, and the dual-arm scenes.</description>
  <maintainer email="dev@dualarm-drake.invalid">dualarm_drake developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
