<!--
  Nano-quadrotor in the style of MuJoCo Menagerie's bitcraze_crazyflie_2: one wrench site, an
  explicit inertial, thrust and body moments as four actuators on that site. The one source of
  this vehicle's physical values.

  Frames: body FLU, origin at the centre of the board (the MPC's vehicle position). SI units.
  m = 0.030 kg, diagonal inertia (1.4e-5, 1.4e-5, 2.2e-5) kg m^2 about the origin.
  Thrust 0 to 0.6 N along body z (thrust-to-weight 2.04, hover 0.294 N); roll and pitch moments
  within +-1.5e-3 N m (angular acceleration 107 rad/s^2), yaw within +-3e-4 N m (13.6 rad/s^2).
  Contacts: one massless collision cylinder "hull", radius 0.069 m (rotor hubs at 0.046 m plus
  the 23 mm discs), from z = -0.015 m (the board stands 15 mm above the ground) to the top
  of the discs.
  Visual meshes are the quadrotor's (python -m mjdmpc.sim.meshes), scaled to a 92 mm frame.
-->
<mujoco model="nanoquad">
  <compiler meshdir="meshes" autolimits="true"/>

  <default>
    <default class="collision">
      <geom group="3" contype="1" conaffinity="1" density="0" rgba="0.5 0.5 0.5 0.3"/>
    </default>
    <default class="visual">
      <geom group="2" contype="0" conaffinity="0" density="0"/>
    </default>
  </default>

  <asset>
    <mesh name="body" file="body.stl" scale="0.25 0.25 0.15"/>
    <mesh name="arm" file="arm.stl" scale="0.27 0.25 0.25"/>
    <mesh name="rotor" file="rotor.stl" scale="0.23 0.23 0.5"/>
    <material name="livery" rgba="0.9 0.9 0.9 1" specular="0.4" shininess="0.5"/>
    <material name="carbon" rgba="0.12 0.12 0.13 1" specular="0.2"/>
    <material name="motor" rgba="0.55 0.56 0.6 1" specular="0.6" shininess="0.8"/>
    <material name="rotor" rgba="0.2 0.2 0.2 0.35"/>
  </asset>

  <worldbody>
    <body name="base">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="0.03" diaginertia="1.4e-5 1.4e-5 2.2e-5"/>
      <geom name="hull" class="collision" type="cylinder" pos="0 0 -0.001" size="0.069 0.014"/>
      <geom name="shell" class="visual" type="mesh" mesh="body" material="livery"/>
      <geom name="arm_fr_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="0.01625 -0.01625 0" euler="0 0 -45"/>
      <geom name="rotor_fr_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="0.0325 -0.0325 0.012"/>
      <geom name="motor_fr_visual" class="visual" type="cylinder" material="motor" pos="0.0325 -0.0325 0.005" size="0.004 0.005"/>
      <geom name="arm_fl_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="0.01625 0.01625 0" euler="0 0 45"/>
      <geom name="rotor_fl_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="0.0325 0.0325 0.012"/>
      <geom name="motor_fl_visual" class="visual" type="cylinder" material="motor" pos="0.0325 0.0325 0.005" size="0.004 0.005"/>
      <geom name="arm_rl_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="-0.01625 0.01625 0" euler="0 0 135"/>
      <geom name="rotor_rl_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="-0.0325 0.0325 0.012"/>
      <geom name="motor_rl_visual" class="visual" type="cylinder" material="motor" pos="-0.0325 0.0325 0.005" size="0.004 0.005"/>
      <geom name="arm_rr_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="-0.01625 -0.01625 0" euler="0 0 -135"/>
      <geom name="rotor_rr_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="-0.0325 -0.0325 0.012"/>
      <geom name="motor_rr_visual" class="visual" type="cylinder" material="motor" pos="-0.0325 -0.0325 0.005" size="0.004 0.005"/>
      <site name="actuation" pos="0 0 0" size="0.002"/>
    </body>
  </worldbody>

  <actuator>
    <general name="thrust" site="actuation" gear="0 0 1 0 0 0" ctrlrange="0 0.6"/>
    <general name="x_moment" site="actuation" gear="0 0 0 1 0 0" ctrlrange="-1.5e-3 1.5e-3"/>
    <general name="y_moment" site="actuation" gear="0 0 0 0 1 0" ctrlrange="-1.5e-3 1.5e-3"/>
    <general name="z_moment" site="actuation" gear="0 0 0 0 0 1" ctrlrange="-3e-4 3e-4"/>
  </actuator>
</mujoco>
