<!-- A vehicle of our own in the style of the authors' MuJoCo model (model/uav_MW.xml of their
     public repository), for `plant = "mjcf"`: hinged rotor bodies carrying the motor sites, a
     platform whose centre of mass is not at its frame's origin (joint 1 sits 1.9 cm below it),
     a 6-cm box payload hung 3 cm above its centre by a 500 N/m spring cable, air on, RK4 at 1 ms.
     Masses are Table 3's: platform 1.436 kg (base 1.0, legs 0.156, four rotors 0.07 each), links
     0.118 and 0.225 kg, payload 0.24 kg; the map is in tests/data/user_vehicle.toml. -->
<mujoco model="user_vehicle">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81" density="1.225" viscosity="1.8e-5">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0"/>
    <joint damping="0"/>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <freejoint name="base_free"/>
      <inertial pos="0 0 0.0247" mass="1.0" diaginertia="0.0140 0.0072 0.0071"/>
      <geom type="box" size="0.08 0.08 0.02" pos="0 0 0.0247" rgba=".3 .3 .3 1"/>
      <body name="legs" pos="0 0 -0.1">
        <inertial pos="0 0 0" mass="0.156" diaginertia="0.0010 0.0010 0.0015"/>
        <geom type="box" size="0.1 0.1 0.005" rgba=".4 .4 .4 1"/>
      </body>
      <body name="rotor_fl" pos="0.15909903 0.15909903 0.065">
        <joint name="spin_fl" type="hinge" axis="0 0 1" damping="0.01"/>
        <inertial pos="0 0 0" mass="0.07" diaginertia="2e-5 2e-5 4e-5"/>
        <geom type="cylinder" size="0.06 0.005" rgba=".2 .2 .8 .5"/>
        <site name="motor_fl" pos="0 0 0" size="0.01"/>
      </body>
      <body name="rotor_rl" pos="-0.15909903 0.15909903 0.065">
        <joint name="spin_rl" type="hinge" axis="0 0 1" damping="0.01"/>
        <inertial pos="0 0 0" mass="0.07" diaginertia="2e-5 2e-5 4e-5"/>
        <geom type="cylinder" size="0.06 0.005" rgba=".2 .2 .8 .5"/>
        <site name="motor_rl" pos="0 0 0" size="0.01"/>
      </body>
      <body name="rotor_rr" pos="-0.15909903 -0.15909903 0.065">
        <joint name="spin_rr" type="hinge" axis="0 0 1" damping="0.01"/>
        <inertial pos="0 0 0" mass="0.07" diaginertia="2e-5 2e-5 4e-5"/>
        <geom type="cylinder" size="0.06 0.005" rgba=".2 .2 .8 .5"/>
        <site name="motor_rr" pos="0 0 0" size="0.01"/>
      </body>
      <body name="rotor_fr" pos="0.15909903 -0.15909903 0.065">
        <joint name="spin_fr" type="hinge" axis="0 0 1" damping="0.01"/>
        <inertial pos="0 0 0" mass="0.07" diaginertia="2e-5 2e-5 4e-5"/>
        <geom type="cylinder" size="0.06 0.005" rgba=".2 .2 .8 .5"/>
        <site name="motor_fr" pos="0 0 0" size="0.01"/>
      </body>
      <body name="arm1" pos="0 0 0">
        <joint name="arm_yaw" type="hinge" axis="0 0 1"/>
        <inertial pos="0 0 -0.0274" mass="0.118" diaginertia="1.843e-4 1.525e-4 0.515e-4"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.0548" size="0.01" rgba=".1 .6 .1 1"/>
        <body name="arm2" pos="0 0 -0.0548">
          <joint name="arm_pitch" type="hinge" axis="0 1 0" range="-1.0471975512 1.0471975512"/>
          <inertial pos="0 0 -0.02945" mass="0.225" diaginertia="2.465e-4 1.763e-4 1.090e-4"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.0589" size="0.008" rgba=".1 .8 .4 1"/>
          <site name="hook" pos="0 0 -0.0589" size="0.008"/>
        </body>
      </body>
    </body>
    <body name="box" pos="0 0 -1.2937">
      <freejoint name="box_free"/>
      <inertial pos="0 0 0" mass="0.24" diaginertia="1.44e-4 1.44e-4 1.44e-4"/>
      <geom type="box" size="0.03 0.03 0.03" rgba=".9 .6 .1 1"/>
      <site name="attach" pos="0 0 0.03" size="0.01"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="cable" stiffness="500" damping="0" springlength="0 1.15" width="0.003">
      <site site="hook"/>
      <site site="attach"/>
    </spatial>
  </tendon>
  <actuator>
    <motor name="m_fl" site="motor_fl" gear="0 0 8.25 0 0 0.1452" ctrlrange="0 1"/>
    <motor name="m_rl" site="motor_rl" gear="0 0 8.25 0 0 -0.1452" ctrlrange="0 1"/>
    <motor name="m_rr" site="motor_rr" gear="0 0 8.25 0 0 0.1452" ctrlrange="0 1"/>
    <motor name="m_fr" site="motor_fr" gear="0 0 8.25 0 0 -0.1452" ctrlrange="0 1"/>
    <motor name="arm_a1" joint="arm_yaw" gear="0.2" ctrlrange="-1 1"/>
    <motor name="arm_a2" joint="arm_pitch" gear="0.2" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
