<!--
  Hexarotor (flat hexagon), the one source of this vehicle's physical values.

  Frames: body FLU, origin at the centre of the central box (the MPC's vehicle position). SI units.
  Mass per mass geom (class "mass", no contacts; MuJoCo computes the inertia): central box 1.04 kg, 6 arms x 0.05 kg,
  6 motors x 0.08 kg, 6 propellers x 0.01 kg, 4 legs x 0.02 kg, 4 feet x 0.01 kg: m = 2.00 kg.
  Rotors on a 0.25 m circle at 30 + 60 k degrees, spinning alternately (r1, r3, r5
  counter-clockwise seen from above: drag torque gear -0.016 m; r2, r4, r6 clockwise: +0.016 m).
  Thrust-to-weight 2.0: hover m g / 6 = 3.27 N per rotor, ctrlrange 0 to 6.54 N.
  Contacts: one massless collision cylinder "hull", radius 0.35 m (rotor circle 0.25 m plus the
  0.1 m discs), from the feet (z = -0.132 m) to the top of the shell (z = 0.044 m).
  Visual meshes are the quadrotor's (python -m mjdmpc.sim.meshes), the arm stretched to 0.25 m.
-->
<mujoco model="hexarotor">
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
    <mesh name="body" file="body.stl" scale="1.25 1.25 1.1"/>
    <mesh name="arm" file="arm.stl" scale="1.4706 1 1"/>
    <mesh name="rotor" file="rotor.stl"/>
    <material name="livery" rgba="0.9 0.9 0.9 1" specular="0.4" shininess="0.5"/>
    <material name="carbon" rgba="0.12 0.12 0.13 1" specular="0.2"/>
    <material name="motor" rgba="0.55 0.56 0.6 1" specular="0.6" shininess="0.8"/>
    <material name="rotor" rgba="0.2 0.2 0.2 0.35"/>
  </asset>

  <worldbody>
    <body name="base">
      <freejoint name="root"/>
      <geom name="hull" class="collision" type="cylinder" pos="0 0 -0.044" size="0.35 0.088"/>
      <geom name="frame" class="mass" type="box" size="0.09 0.07 0.03" mass="1.04"/>
      <geom name="arm_r1" class="mass" type="capsule" fromto="0 0 0  0.2165 0.1250 0" size="0.009" mass="0.05"/>
      <geom name="motor_r1" class="mass" type="cylinder" pos="0.2165 0.1250 0.015" size="0.016 0.015" mass="0.08"/>
      <geom name="prop_r1" class="mass" type="cylinder" pos="0.2165 0.1250 0.035" size="0.1 0.0025" mass="0.01"/>
      <geom name="arm_r2" class="mass" type="capsule" fromto="0 0 0  0.0000 0.2500 0" size="0.009" mass="0.05"/>
      <geom name="motor_r2" class="mass" type="cylinder" pos="0.0000 0.2500 0.015" size="0.016 0.015" mass="0.08"/>
      <geom name="prop_r2" class="mass" type="cylinder" pos="0.0000 0.2500 0.035" size="0.1 0.0025" mass="0.01"/>
      <geom name="arm_r3" class="mass" type="capsule" fromto="0 0 0  -0.2165 0.1250 0" size="0.009" mass="0.05"/>
      <geom name="motor_r3" class="mass" type="cylinder" pos="-0.2165 0.1250 0.015" size="0.016 0.015" mass="0.08"/>
      <geom name="prop_r3" class="mass" type="cylinder" pos="-0.2165 0.1250 0.035" size="0.1 0.0025" mass="0.01"/>
      <geom name="arm_r4" class="mass" type="capsule" fromto="0 0 0  -0.2165 -0.1250 0" size="0.009" mass="0.05"/>
      <geom name="motor_r4" class="mass" type="cylinder" pos="-0.2165 -0.1250 0.015" size="0.016 0.015" mass="0.08"/>
      <geom name="prop_r4" class="mass" type="cylinder" pos="-0.2165 -0.1250 0.035" size="0.1 0.0025" mass="0.01"/>
      <geom name="arm_r5" class="mass" type="capsule" fromto="0 0 0  -0.0000 -0.2500 0" size="0.009" mass="0.05"/>
      <geom name="motor_r5" class="mass" type="cylinder" pos="-0.0000 -0.2500 0.015" size="0.016 0.015" mass="0.08"/>
      <geom name="prop_r5" class="mass" type="cylinder" pos="-0.0000 -0.2500 0.035" size="0.1 0.0025" mass="0.01"/>
      <geom name="arm_r6" class="mass" type="capsule" fromto="0 0 0  0.2165 -0.1250 0" size="0.009" mass="0.05"/>
      <geom name="motor_r6" class="mass" type="cylinder" pos="0.2165 -0.1250 0.015" size="0.016 0.015" mass="0.08"/>
      <geom name="prop_r6" class="mass" type="cylinder" pos="0.2165 -0.1250 0.035" size="0.1 0.0025" mass="0.01"/>
      <geom name="leg_fr" class="mass" type="capsule" fromto="0.06 -0.045 -0.03  0.09 -0.08 -0.12" size="0.006" mass="0.02"/>
      <geom name="foot_fr" class="mass" type="sphere" pos="0.09 -0.08 -0.12" size="0.012" mass="0.01"/>
      <geom name="leg_fl" class="mass" type="capsule" fromto="0.06 0.045 -0.03  0.09 0.08 -0.12" size="0.006" mass="0.02"/>
      <geom name="foot_fl" class="mass" type="sphere" pos="0.09 0.08 -0.12" size="0.012" mass="0.01"/>
      <geom name="leg_rl" class="mass" type="capsule" fromto="-0.06 0.045 -0.03  -0.09 0.08 -0.12" size="0.006" mass="0.02"/>
      <geom name="foot_rl" class="mass" type="sphere" pos="-0.09 0.08 -0.12" size="0.012" mass="0.01"/>
      <geom name="leg_rr" class="mass" type="capsule" fromto="-0.06 -0.045 -0.03  -0.09 -0.08 -0.12" size="0.006" mass="0.02"/>
      <geom name="foot_rr" class="mass" type="sphere" pos="-0.09 -0.08 -0.12" size="0.012" mass="0.01"/>
      <geom name="shell" class="visual" type="mesh" mesh="body" material="livery"/>
      <geom name="arm_r1_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="0.1083 0.0625 0" euler="0 0 30.0"/>
      <geom name="rotor_r1_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="0.2165 0.1250 0.035"/>
      <geom name="motor_r1_visual" class="visual" type="cylinder" material="motor" pos="0.2165 0.1250 0.015" size="0.016 0.015"/>
      <geom name="arm_r2_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="0.0000 0.1250 0" euler="0 0 90.0"/>
      <geom name="rotor_r2_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="0.0000 0.2500 0.035"/>
      <geom name="motor_r2_visual" class="visual" type="cylinder" material="motor" pos="0.0000 0.2500 0.015" size="0.016 0.015"/>
      <geom name="arm_r3_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="-0.1083 0.0625 0" euler="0 0 150.0"/>
      <geom name="rotor_r3_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="-0.2165 0.1250 0.035"/>
      <geom name="motor_r3_visual" class="visual" type="cylinder" material="motor" pos="-0.2165 0.1250 0.015" size="0.016 0.015"/>
      <geom name="arm_r4_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="-0.1083 -0.0625 0" euler="0 0 210.0"/>
      <geom name="rotor_r4_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="-0.2165 -0.1250 0.035"/>
      <geom name="motor_r4_visual" class="visual" type="cylinder" material="motor" pos="-0.2165 -0.1250 0.015" size="0.016 0.015"/>
      <geom name="arm_r5_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="-0.0000 -0.1250 0" euler="0 0 270.0"/>
      <geom name="rotor_r5_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="-0.0000 -0.2500 0.035"/>
      <geom name="motor_r5_visual" class="visual" type="cylinder" material="motor" pos="-0.0000 -0.2500 0.015" size="0.016 0.015"/>
      <geom name="arm_r6_visual" class="visual" type="mesh" mesh="arm" material="carbon" pos="0.1083 -0.0625 0" euler="0 0 330.0"/>
      <geom name="rotor_r6_visual" class="visual" type="mesh" mesh="rotor" material="rotor" pos="0.2165 -0.1250 0.035"/>
      <geom name="motor_r6_visual" class="visual" type="cylinder" material="motor" pos="0.2165 -0.1250 0.015" size="0.016 0.015"/>
      <geom name="leg_fr_visual" class="visual" type="capsule" material="carbon" fromto="0.06 -0.045 -0.03  0.09 -0.08 -0.12" size="0.006"/>
      <geom name="leg_fl_visual" class="visual" type="capsule" material="carbon" fromto="0.06 0.045 -0.03  0.09 0.08 -0.12" size="0.006"/>
      <geom name="leg_rl_visual" class="visual" type="capsule" material="carbon" fromto="-0.06 0.045 -0.03  -0.09 0.08 -0.12" size="0.006"/>
      <geom name="leg_rr_visual" class="visual" type="capsule" material="carbon" fromto="-0.06 -0.045 -0.03  -0.09 -0.08 -0.12" size="0.006"/>
      <site name="rotor_r1" pos="0.2165 0.1250 0.035" size="0.005"/>
      <site name="rotor_r2" pos="0.0000 0.2500 0.035" size="0.005"/>
      <site name="rotor_r3" pos="-0.2165 0.1250 0.035" size="0.005"/>
      <site name="rotor_r4" pos="-0.2165 -0.1250 0.035" size="0.005"/>
      <site name="rotor_r5" pos="-0.0000 -0.2500 0.035" size="0.005"/>
      <site name="rotor_r6" pos="0.2165 -0.1250 0.035" size="0.005"/>
    </body>
  </worldbody>

  <actuator>
    <general name="thrust_r1" site="rotor_r1" gear="0 0 1 0 0 -0.016" ctrlrange="0 6.54"/>
    <general name="thrust_r2" site="rotor_r2" gear="0 0 1 0 0 0.016" ctrlrange="0 6.54"/>
    <general name="thrust_r3" site="rotor_r3" gear="0 0 1 0 0 -0.016" ctrlrange="0 6.54"/>
    <general name="thrust_r4" site="rotor_r4" gear="0 0 1 0 0 0.016" ctrlrange="0 6.54"/>
    <general name="thrust_r5" site="rotor_r5" gear="0 0 1 0 0 -0.016" ctrlrange="0 6.54"/>
    <general name="thrust_r6" site="rotor_r6" gear="0 0 1 0 0 0.016" ctrlrange="0 6.54"/>
  </actuator>
</mujoco>
