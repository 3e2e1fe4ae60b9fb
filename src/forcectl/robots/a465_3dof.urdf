<?xml version="1.0"?>
<!--
  CRS Robotics A465, joints 1-3 active, joints 4-6 braked straight (an elbow arm whose
  forearm runs from the elbow to the tool tip).  Built for forcectl; see docs/robot.md.

  PROVENANCE of every number (F = found in public documentation, agreeing sources;
  C = CAD-derived from a public SolidWorks-exported URDF, unverified; E = estimate):
    base plate -> J2 axis          0.3302 m   F (13 in)
    J2 -> J3 (shoulder -> elbow)    0.3048 m   F (12 in)
    J3 -> wrist centre              0.3302 m   F (13 in)
    wrist centre -> flange          0.0762 m   F (3 in)
    flange -> tool tip (sensor+probe) 0.05 m   E (makes the paper's start point reachable with
                                                  the wrist straight and the tool normal to the wall)
    joint limits J1..J3  +-175, +-90, +-110 deg  F
    speed limits J1..J3  180 deg/s = 3.1416 rad/s F
    torque limits J1..J3 39.5, 66.08, 39.5 N m    F (from a public URDF, provenance unknown)
    link1 mass 7.66 kg, COM 0.122 m up the J1 axis, Izz 0.162 kg m^2    C
      (Ixx, Iyy of link1 do not enter the dynamics: link1 only turns about z; set to 0.1, E)
    link2 mass 4.909 kg, COM 0.0929 m from J2 along the arm,
      inertia about COM diag(0.0629, 0.0657, 0.0142) kg m^2             C
    link3 (forearm + braked wrist, lumped) 3.43 kg, COM 0.176 m from J3 along the forearm,
      inertia about COM diag(0.0508, 0.0508, 0.0055) kg m^2             C
    tool (force sensor + probe) 0.5 kg, COM 0.025 m beyond the flange, small inertia  E
    viscous friction D = 5 N m s/rad per joint   E (harmonic drive, order of magnitude)
    Coulomb friction 2 N m per joint              E (plant only, unmodelled by the controller)
    reflected motor inertia (armature) 0.3 kg m^2 per joint: see a465_3dof.yaml   E
  Zero configuration: arm and forearm vertical (+z); positive J2, J3 tilt toward +x.
-->
<robot name="a465_3dof">
  <link name="base_link"/>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0543" upper="3.0543" effort="39.5" velocity="3.1416"/>
    <dynamics damping="5.0" friction="2.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.122" rpy="0 0 0"/>
      <mass value="7.66"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.162"/>
    </inertial>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.3302" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="66.08" velocity="3.1416"/>
    <dynamics damping="5.0" friction="2.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 0.0929" rpy="0 0 0"/>
      <mass value="4.909"/>
      <inertia ixx="0.0629" ixy="0" ixz="0" iyy="0.0657" iyz="0" izz="0.0142"/>
    </inertial>
  </link>

  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0.3048" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.9199" upper="1.9199" effort="39.5" velocity="3.1416"/>
    <dynamics damping="5.0" friction="2.0"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0 0 0.176" rpy="0 0 0"/>
      <mass value="3.43"/>
      <inertia ixx="0.0508" ixy="0" ixz="0" iyy="0.0508" iyz="0" izz="0.0055"/>
    </inertial>
  </link>

  <joint name="tool_mount" type="fixed">
    <parent link="link3"/>
    <child link="tool"/>
    <origin xyz="0 0 0.4064" rpy="0 0 0"/>
  </joint>
  <link name="tool">
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0001"/>
    </inertial>
  </link>

  <joint name="tool_tip_joint" type="fixed">
    <parent link="tool"/>
    <child link="tool_tip"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>
  <link name="tool_tip"/>
</robot>
