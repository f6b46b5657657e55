<mujoco model="quadarm_rigid">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <worldbody>
    <light pos="0 0 6" dir="0 0 -1" directional="true"/>
    <body name="uav" pos="0 0 0">
      <freejoint name="uav_free"/>
      <inertial pos="0 0 0" mass="1.436" diaginertia="0.02054 0.0105 0.01039"/>
      <geom type="box" size="0.08 0.08 0.02" rgba=".3 .3 .3 1"/>
      <geom type="capsule" fromto="-0.159099025767 -0.159099025767 0 0.159099025767 0.159099025767 0" size="0.008" rgba=".3 .3 .3 1"/>
      <geom type="capsule" fromto="-0.159099025767 0.159099025767 0 0.159099025767 -0.159099025767 0" size="0.008" rgba=".3 .3 .3 1"/>
      <site name="rotor0" pos="0.159099025767 0.159099025767 0" size="0.06 0.005" type="cylinder" rgba=".2 .2 .8 .5"/>
      <site name="rotor1" pos="-0.159099025767 0.159099025767 0" size="0.06 0.005" type="cylinder" rgba=".2 .2 .8 .5"/>
      <site name="rotor2" pos="-0.159099025767 -0.159099025767 0" size="0.06 0.005" type="cylinder" rgba=".2 .2 .8 .5"/>
      <site name="rotor3" pos="0.159099025767 -0.159099025767 0" size="0.06 0.005" type="cylinder" rgba=".2 .2 .8 .5"/>
      <body name="link1" pos="0 0 0">
        <joint name="alpha1" type="hinge" axis="0 0 1"/>
        <inertial pos="0 0 -0.0274" mass="0.118" diaginertia="0.0001843 0.0001525 5.15e-05"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.0548" size="0.01" rgba=".1 .6 .1 1"/>
        <body name="link2" pos="0 0 -0.0548">
          <joint name="alpha2" type="hinge" axis="0 1 0" limited="false"/>
          <inertial pos="0 0 -0.02945" mass="0.225" diaginertia="0.0002465 0.0001763 0.000109"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.0589" size="0.008" rgba=".1 .8 .4 1"/>
          <site name="hook" pos="0 0 -0.0589" size="0.008"/>
          <body name="payload" pos="0 0 -0.0589">
            <joint name="swing_y" type="hinge" axis="0 1 0"/>
            <joint name="swing_x" type="hinge" axis="1 0 0"/>
            <inertial pos="0 0 -1.15" mass="0.24" diaginertia="1e-10 1e-10 1e-10"/>
            <geom type="capsule" fromto="0 0 0 0 0 -1.15" size="0.003" rgba=".8 .1 .1 1"/>
            <geom type="sphere" pos="0 0 -1.15" size="0.03" rgba=".9 .6 .1 1"/>
            <site name="payload" pos="0 0 -1.15" size="0.01"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="rotor0" site="rotor0" gear="0 0 1 0 0 0.0175940438871" ctrlrange="0 8.25237229465"/>
    <motor name="rotor1" site="rotor1" gear="0 0 1 0 0 -0.0175940438871" ctrlrange="0 8.25237229465"/>
    <motor name="rotor2" site="rotor2" gear="0 0 1 0 0 0.0175940438871" ctrlrange="0 8.25237229465"/>
    <motor name="rotor3" site="rotor3" gear="0 0 1 0 0 -0.0175940438871" ctrlrange="0 8.25237229465"/>
    <motor name="tau_a1" joint="alpha1" gear="1" ctrlrange="-0.2 0.2"/>
    <motor name="tau_a2" joint="alpha2" gear="1" ctrlrange="-0.2 0.2"/>
  </actuator>
</mujoco>
