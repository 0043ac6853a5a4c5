<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>reentry_estimator</name>
  <version>0.1.0</version>
  <description>
    Real-time identification of re-entry aerodynamic coefficients from onboard
    measurements: a ratio-model extended Kalman filter compared with Kelsey's
    K-model, with simulator, estimator and bag-player nodes.
  </description>
  <maintainer email="dev@reentry-estimator.invalid">reentry_estimator developers</maintainer>
  <license>Apache-2.0</license>

  <!--
    Every exec_depend is imported by a module of reentry_estimator/ and every
    third-party import has one: test/test_package_deps.py checks both ways.
  -->
  <!-- ROS packages -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- Python libraries, by their rosdep keys -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!--
    fluids (US 1976 standard atmosphere), mcap (bag files), dask and
    distributed (for `reentry-estimator batch` and `montecarlo` on a cluster;
    imported only by those commands) and jsbsim (the flight dynamics engine
    of `simulate` with the jsbsim engine, imported only there) are the only imports
    without an exec_depend here: they have no rosdep keys in ros/rosdistro's
    rosdep/python.yaml (checked: no python3-fluids, python3-mcap,
    python3-dask, python3-distributed or *-pip keys; no jsbsim key, issue 18). They are declared in
    setup.py's install_requires and pinned in requirements.txt, which
    `make venv` installs.
  -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
