<mujoco model="quadarm_tendon">
  <compiler angle="radian" inertiafromgeom="false"/>

  <option timestep="0.001">
    <flag contact="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0"/>
  </default>

  <worldbody>
    <light pos="0 0 6" type="directional"/>
    <body name="uav">
      <inertial pos="0 0 0" mass="1.436" diaginertia="0.02054 0.0105 0.01039"/>
      <joint name="uav_free" type="free"/>
      <geom size="0.08 0.08 0.02" type="box" rgba="0.3 0.3 0.3 1"/>
      <geom size="0.008 0.225" quat="0.707107 0.5 -0.5 0" type="capsule" rgba="0.3 0.3 0.3 1"/>
      <geom size="0.008 0.225" quat="0.707107 -0.5 -0.5 0" type="capsule" rgba="0.3 0.3 0.3 1"/>
      <site name="rotor0" size="0.06 0.005" pos="0.159099 0.159099 0" type="cylinder" rgba="0.2 0.2 0.8 0.5"/>
      <site name="rotor1" size="0.06 0.005" pos="-0.159099 0.159099 0" type="cylinder" rgba="0.2 0.2 0.8 0.5"/>
      <site name="rotor2" size="0.06 0.005" pos="-0.159099 -0.159099 0" type="cylinder" rgba="0.2 0.2 0.8 0.5"/>
      <site name="rotor3" size="0.06 0.005" pos="0.159099 -0.159099 0" type="cylinder" rgba="0.2 0.2 0.8 0.5"/>
      <body name="link1">
        <inertial pos="0 0 -0.0274" mass="0.118" diaginertia="0.0001843 0.0001525 5.15e-05"/>
        <joint name="alpha1"/>
        <geom size="0.01 0.0274" pos="0 0 -0.0274" type="capsule" rgba="0.1 0.6 0.1 1"/>
        <body name="link2" pos="0 0 -0.0548">
          <inertial pos="0 0 -0.02945" mass="0.225" diaginertia="0.0002465 0.0001763 0.000109"/>
          <joint name="alpha2" range="-1.0472 1.0472" axis="0 1 0" limited="true"/>
          <geom size="0.008 0.02945" pos="0 0 -0.02945" type="capsule" rgba="0.1 0.8 0.4 1"/>
          <site name="hook" size="0.008" pos="0 0 -0.0589"/>
        </body>
      </body>
    </body>
    <body name="payload" pos="0 0 -1.2637">
      <inertial pos="0 0 0" mass="0.24" diaginertia="8.64e-05 8.64e-05 8.64e-05"/>
      <joint name="payload_free" type="free"/>
      <geom size="0.03" rgba="0.9 0.6 0.1 1"/>
      <site name="payload" size="0.01"/>
    </body>
  </worldbody>

  <tendon>
    <spatial name="cable" limited="true" range="0 1.15" solreflimit="0.002" solimplimit="0.99 0.999" rgba="0.8 0.1 0.1 1" springlength="1.15">
      <site site="hook"/>
      <site site="payload"/>
    </spatial>
  </tendon>

  <actuator>
    <general name="rotor0" site="rotor0" ctrlrange="0 8.25237" gear="0 0 1 0 0 0.017594"/>
    <general name="rotor1" site="rotor1" ctrlrange="0 8.25237" gear="0 0 1 0 0 -0.017594"/>
    <general name="rotor2" site="rotor2" ctrlrange="0 8.25237" gear="0 0 1 0 0 0.017594"/>
    <general name="rotor3" site="rotor3" ctrlrange="0 8.25237" gear="0 0 1 0 0 -0.017594"/>
    <general name="tau_a1" joint="alpha1" ctrlrange="-0.2 0.2"/>
    <general name="tau_a2" joint="alpha2" ctrlrange="-0.2 0.2"/>
  </actuator>
</mujoco>
