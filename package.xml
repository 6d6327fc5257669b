<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>diffwam_core</name>
  <version>0.1.0</version>
  <description>
    Real-time core of diffwam-exec: SE(3) math, pose history and capture-time lifting of
    DiffWAM trajectory proposals, behind a plain C ABI.
  </description>
  <maintainer email="diffwam-exec@example.org">diffwam-exec developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>cmake</buildtool_depend>
  <build_depend>eigen</build_depend>
  <build_export_depend>eigen</build_export_depend>
  <test_depend>gtest</test_depend>

  <export>
    <build_type>cmake</build_type>
  </export>
</package>
