<!--
  X-configuration quadrotor, the one source of the vehicle's physical values.

  Frames: body frame FLU (x forward, y left, z up), origin at the centre of the central box.
  This origin is the vehicle position the MPC sees. Units: SI (m, kg, N, N m), angles in degrees
  in this file only (MuJoCo's default compiler setting).

  Mass (stated per mass geom, class "mass": inertia computed by MuJoCo from these geoms; they
  collide with nothing):
    central box (frame, battery, electronics)  0.64 kg
    4 arms        x 0.04 kg                      0.16 kg
    4 motors      x 0.06 kg                      0.24 kg
    4 propellers  x 0.01 kg (rotor-disc proxy)   0.04 kg
    4 legs        x 0.02 kg                      0.08 kg
    4 feet        x 0.01 kg                      0.04 kg
    total m                                      1.20 kg
  Visual geoms (class "visual") have zero density and no contacts.

  Contacts: one collision geom, the massless cylinder "hull" around the frame: radius 0.27 m
  (rotor hubs at 0.17 m from the origin plus the 0.1 m rotor discs), from the bottom of the feet
  (z = -0.11 m, so the vehicle stands on the ground as on its feet) to the top of the shell
  (z = 0.04 m). Other vehicles and the ground touch the vehicle there, and a contact
  between two hulls is a UAV-UAV contact: one primitive per vehicle keeps the collision cost of
  a fleet linear in its size.

  Thrust: each rotor is a <general> actuator on a site at the rotor hub whose control is the rotor
  thrust in newtons (gain 1, no bias) along the site's (= body's) z axis. The rotor drag torque is
  proportional to thrust, tau = k_tau * T with k_tau = 0.016 m, and reacts on the body opposite to
  the spin, so it enters the gear's last (z-moment) entry:
    counter-clockwise rotor seen from above (spin +z): gear = "0 0 1 0 0 -0.016"
    clockwise rotor seen from above (spin -z):         gear = "0 0 1 0 0  0.016"
  Diagonal pairs spin the same way (PX4 quad-X): front-right and rear-left counter-clockwise,
  front-left and rear-right clockwise. Rotor hubs at (+-0.12, +-0.12, 0.035) m.

  Control range from a thrust-to-weight ratio TWR = 2.0, with g = 9.81 m/s^2:
    hover thrust per motor  T_hover = m g / 4        = 1.20 * 9.81 / 4 = 2.943 N
    max thrust per motor    T_max   = TWR * m g / 4  = 2.0 * 2.943     = 5.886 N
  so ctrlrange = "0 5.886" (rotors cannot push downwards).

  No <option>: the scene's defaults hold (Euler; the physics step chosen from the loops'
  bandwidth, mjdmpc/sim/physics_step.py). Ground, sky and lights belong
  to the scene (mjdmpc/sim/scene.py), not to this file. Its loop tuning is the reference of
  controllers/vehicle/tuning.py; the gains derived from this file equal it.
-->
<mujoco model="quadrotor">
  <compiler meshdir="meshes" autolimits="true"/>

  <default>
    <default class="mass">
      <geom group="4" contype="0" conaffinity="0" rgba="0.5 0.5 0.5 1"/>
    </default>
    <default class="collision">
      <geom group="3" contype="1" conaffinity="1" density="0" rgba="0.5 0.5 0.5 0.3"/>
    </default>
    <default class="visual">
      <geom group="2" contype="0" conaffinity="0" density="0"/>
    </default>
  </default>

  <asset>
    <mesh name="body" file="body.stl"/>
    <mesh name="arm" file="arm.stl"/>
    <mesh name="rotor" file="rotor.stl"/>
    <material name="livery" rgba="0.9 0.9 0.9 1" specular="0.4" shininess="0.5"/>
    <material name="carbon" rgba="0.12 0.12 0.13 1" specular="0.2"/>
    <material name="motor" rgba="0.55 0.56 0.6 1" specular="0.6" shininess="0.8"/>
    <material name="rotor" rgba="0.2 0.2 0.2 0.35"/>
  </asset>

  <worldbody>
    <body name="base">
      <freejoint name="root"/>
      <geom name="hull" class="collision" type="cylinder" pos="0 0 -0.035" size="0.27 0.075"/>

      <geom name="frame" class="mass" type="box" size="0.07 0.05 0.025" mass="0.64"/>
      <geom name="arm_fr" class="mass" type="capsule" fromto="0 0 0  0.12 -0.12 0" size="0.008" mass="0.04"/>
      <geom name="arm_fl" class="mass" type="capsule" fromto="0 0 0  0.12  0.12 0" size="0.008" mass="0.04"/>
      <geom name="arm_rl" class="mass" type="capsule" fromto="0 0 0 -0.12  0.12 0" size="0.008" mass="0.04"/>
      <geom name="arm_rr" class="mass" type="capsule" fromto="0 0 0 -0.12 -0.12 0" size="0.008" mass="0.04"/>
      <geom name="motor_fr" class="mass" type="cylinder" pos=" 0.12 -0.12 0.015" size="0.014 0.015" mass="0.06"/>
      <geom name="motor_fl" class="mass" type="cylinder" pos=" 0.12  0.12 0.015" size="0.014 0.015" mass="0.06"/>
      <geom name="motor_rl" class="mass" type="cylinder" pos="-0.12  0.12 0.015" size="0.014 0.015" mass="0.06"/>
      <geom name="motor_rr" class="mass" type="cylinder" pos="-0.12 -0.12 0.015" size="0.014 0.015" mass="0.06"/>
      <geom name="prop_fr" class="mass" type="cylinder" pos=" 0.12 -0.12 0.035" size="0.1 0.0025" mass="0.01"/>
      <geom name="prop_fl" class="mass" type="cylinder" pos=" 0.12  0.12 0.035" size="0.1 0.0025" mass="0.01"/>
      <geom name="prop_rl" class="mass" type="cylinder" pos="-0.12  0.12 0.035" size="0.1 0.0025" mass="0.01"/>
      <geom name="prop_rr" class="mass" type="cylinder" pos="-0.12 -0.12 0.035" size="0.1 0.0025" mass="0.01"/>
      <geom name="leg_fr" class="mass" type="capsule" fromto=" 0.05 -0.035 -0.025  0.07 -0.06 -0.1" size="0.005" mass="0.02"/>
      <geom name="leg_fl" class="mass" type="capsule" fromto=" 0.05  0.035 -0.025  0.07  0.06 -0.1" size="0.005" mass="0.02"/>
      <geom name="leg_rl" class="mass" type="capsule" fromto="-0.05  0.035 -0.025 -0.07  0.06 -0.1" size="0.005" mass="0.02"/>
      <geom name="leg_rr" class="mass" type="capsule" fromto="-0.05 -0.035 -0.025 -0.07 -0.06 -0.1" size="0.005" mass="0.02"/>
      <geom name="foot_fr" class="mass" type="sphere" pos=" 0.07 -0.06 -0.1" size="0.01" mass="0.01"/>
      <geom name="foot_fl" class="mass" type="sphere" pos=" 0.07  0.06 -0.1" size="0.01" mass="0.01"/>
      <geom name="foot_rl" class="mass" type="sphere" pos="-0.07  0.06 -0.1" size="0.01" mass="0.01"/>
      <geom name="foot_rr" class="mass" type="sphere" pos="-0.07 -0.06 -0.1" size="0.01" mass="0.01"/>

      <geom name="shell" class="visual" type="mesh" mesh="body" material="livery"/>
      <geom name="arm_fr_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos=" 0.06 -0.06 0" euler="0 0 -45"/>
      <geom name="arm_fl_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos=" 0.06  0.06 0" euler="0 0 45"/>
      <geom name="arm_rl_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="-0.06  0.06 0" euler="0 0 135"/>
      <geom name="arm_rr_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="-0.06 -0.06 0" euler="0 0 -135"/>
      <geom name="rotor_fr_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos=" 0.12 -0.12 0.035"/>
      <geom name="rotor_fl_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos=" 0.12  0.12 0.035"/>
      <geom name="rotor_rl_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="-0.12  0.12 0.035"/>
      <geom name="rotor_rr_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="-0.12 -0.12 0.035"/>
      <geom name="motor_fr_visual" class="visual" type="cylinder" material="motor" pos=" 0.12 -0.12 0.015" size="0.014 0.015"/>
      <geom name="motor_fl_visual" class="visual" type="cylinder" material="motor" pos=" 0.12  0.12 0.015" size="0.014 0.015"/>
      <geom name="motor_rl_visual" class="visual" type="cylinder" material="motor" pos="-0.12  0.12 0.015" size="0.014 0.015"/>
      <geom name="motor_rr_visual" class="visual" type="cylinder" material="motor" pos="-0.12 -0.12 0.015" size="0.014 0.015"/>
      <geom name="leg_fr_visual" class="visual" type="capsule" material="carbon" fromto=" 0.05 -0.035 -0.025  0.07 -0.06 -0.1" size="0.005"/>
      <geom name="leg_fl_visual" class="visual" type="capsule" material="carbon" fromto=" 0.05  0.035 -0.025  0.07  0.06 -0.1" size="0.005"/>
      <geom name="leg_rl_visual" class="visual" type="capsule" material="carbon" fromto="-0.05  0.035 -0.025 -0.07  0.06 -0.1" size="0.005"/>
      <geom name="leg_rr_visual" class="visual" type="capsule" material="carbon" fromto="-0.05 -0.035 -0.025 -0.07 -0.06 -0.1" size="0.005"/>

      <site name="rotor_fr" pos=" 0.12 -0.12 0.035" size="0.005"/>
      <site name="rotor_fl" pos=" 0.12  0.12 0.035" size="0.005"/>
      <site name="rotor_rl" pos="-0.12  0.12 0.035" size="0.005"/>
      <site name="rotor_rr" pos="-0.12 -0.12 0.035" size="0.005"/>
    </body>
  </worldbody>

  <actuator>
    <general name="thrust_fr" site="rotor_fr" gear="0 0 1 0 0 -0.016" ctrlrange="0 5.886"/>
    <general name="thrust_rl" site="rotor_rl" gear="0 0 1 0 0 -0.016" ctrlrange="0 5.886"/>
    <general name="thrust_fl" site="rotor_fl" gear="0 0 1 0 0 0.016" ctrlrange="0 5.886"/>
    <general name="thrust_rr" site="rotor_rr" gear="0 0 1 0 0 0.016" ctrlrange="0 5.886"/>
  </actuator>
</mujoco>
