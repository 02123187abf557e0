<!--
  The room the simulated robot patrols: walls, a refrigerator, a counter under a wall cabinet, and a room door that
  opens onto a corridor. studio/sim/scene.py loads this file and grafts in two models from gymnasium-robotics:
  the Fetch robot (into body "robot") and the Franka Kitchen hinged cabinet (into body "cabinet_mount").

  Conventions: metres, radians, z up. Room interior x in [0, 6], y in [0, 5]; the door is in the east wall (x = 6).
  Every hinge opens with a positive angle; the angle 0 is closed. Geoms in group 2 (the ceiling) are rendered by
  the robot's camera but left out of the 3D overview so it can be seen from above.
-->
<mujoco model="state-studio-room">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" gravity="0 0 0"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="0"/>
    <headlight ambient="0.15 0.15 0.15" diffuse="0.15 0.15 0.15" specular="0.05 0.05 0.05"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="flat" rgb1="0.92 0.92 0.9" rgb2="0.92 0.92 0.9" width="8" height="8"/>
    <material name="floor" rgba="0.62 0.52 0.40 1" specular="0.1"/>
    <material name="rug" rgba="0.55 0.18 0.16 1" specular="0"/>
    <material name="wall" rgba="0.86 0.84 0.76 1" specular="0.05"/>
    <material name="ceiling" rgba="0.95 0.95 0.95 1" specular="0"/>
    <material name="trim" rgba="0.97 0.97 0.95 1" specular="0.2"/>
    <material name="steel" rgba="0.58 0.60 0.63 1" specular="0.6" shininess="0.7"/>
    <material name="steel_dark" rgba="0.30 0.31 0.33 1" specular="0.5"/>
    <material name="fridge_inner" rgba="0.96 0.97 0.98 1" specular="0.3"/>
    <material name="glass" rgba="0.80 0.90 0.95 1" specular="0.8"/>
    <material name="wood_door" rgba="0.50 0.30 0.15 1" specular="0.2"/>
    <material name="counter" rgba="0.90 0.90 0.88 1" specular="0.3"/>
    <material name="counter_top" rgba="0.20 0.20 0.22 1" specular="0.5"/>
    <material name="corridor_floor" rgba="0.30 0.42 0.55 1" specular="0.1"/>
    <material name="corridor_wall" rgba="0.20 0.62 0.48 1" specular="0.05"/>
    <material name="poster" rgba="0.95 0.75 0.10 1"/>
    <material name="red" rgba="0.85 0.15 0.12 1"/>
    <material name="green" rgba="0.15 0.65 0.25 1"/>
    <material name="orange" rgba="0.95 0.55 0.10 1"/>
    <material name="white" rgba="0.98 0.98 0.98 1"/>
    <material name="cream" rgba="0.95 0.90 0.78 1"/>
    <material name="yellow" rgba="0.95 0.85 0.20 1"/>
    <material name="blue" rgba="0.20 0.35 0.80 1"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" density="300"/>
    <joint damping="1"/>
  </default>

  <worldbody>
    <light name="ceiling_main" pos="3 2.5 2.3" dir="0 0 -1" directional="false" castshadow="false"
           diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1" attenuation="1 0 0" cutoff="180" exponent="0"/>
    <light name="ceiling_side" pos="1.5 3.5 2.3" dir="0.2 0.3 -1" directional="false" castshadow="false"
           diffuse="0.3 0.3 0.3" specular="0 0 0" attenuation="1 0 0" cutoff="180" exponent="0"/>
    <light name="corridor" pos="7.3 2.5 2.3" dir="0 0 -1" directional="false" castshadow="false"
           diffuse="0.9 0.9 0.85" specular="0.1 0.1 0.1" attenuation="1 0 0" cutoff="180" exponent="0"/>

    <!-- the room -->
    <geom name="floor" type="plane" pos="3 2.5 0" size="3 2.5 0.1" material="floor"/>
    <geom name="rug" type="box" pos="3.0 1.7 0.002" size="1.2 0.8 0.002" material="rug"/>
    <geom name="wall_north" type="box" pos="3 5.05 1.3" size="3.1 0.05 1.3" material="wall"/>
    <geom name="wall_south" type="box" pos="3 -0.05 1.3" size="3.1 0.05 1.3" material="wall"/>
    <geom name="wall_west" type="box" pos="-0.05 2.5 1.3" size="0.05 2.5 1.3" material="wall"/>
    <geom name="wall_east_s" type="box" pos="6.05 1.0 1.3" size="0.05 1.0 1.3" material="wall"/>
    <geom name="wall_east_n" type="box" pos="6.05 3.95 1.3" size="0.05 1.05 1.3" material="wall"/>
    <geom name="wall_east_top" type="box" pos="6.05 2.45 2.35" size="0.05 0.45 0.25" material="wall"/>
    <geom name="ceiling" type="box" pos="3 2.5 2.65" size="3.1 2.6 0.05" material="ceiling" group="2"/>
    <geom name="door_trim_s" type="box" pos="5.98 1.97 1.05" size="0.03 0.03 1.05" material="trim"/>
    <geom name="door_trim_n" type="box" pos="5.98 2.93 1.05" size="0.03 0.03 1.05" material="trim"/>
    <geom name="door_trim_top" type="box" pos="5.98 2.45 2.13" size="0.03 0.51 0.03" material="trim"/>

    <!-- the corridor behind the room door: bright and differently coloured, so an open door shows -->
    <geom name="corridor_floor" type="plane" pos="7.3 2.5 0" size="1.2 2.0 0.1" material="corridor_floor"/>
    <geom name="corridor_far" type="box" pos="8.55 2.5 1.3" size="0.05 2.0 1.3" material="corridor_wall"/>
    <geom name="corridor_s" type="box" pos="7.3 0.45 1.3" size="1.2 0.05 1.3" material="corridor_wall"/>
    <geom name="corridor_n" type="box" pos="7.3 4.55 1.3" size="1.2 0.05 1.3" material="corridor_wall"/>
    <geom name="corridor_ceiling" type="box" pos="7.3 2.5 2.65" size="1.3 2.1 0.05" material="ceiling" group="2"/>
    <geom name="poster" type="box" pos="8.49 2.45 1.3" size="0.01 0.4 0.55" material="poster"/>

    <!-- refrigerator against the north wall; the door is hinged on its right edge and swings into the room -->
    <body name="fridge" pos="1.2 4.62 0">
      <geom name="fridge_back" type="box" pos="0 0.32 0.9" size="0.38 0.03 0.9" material="steel"/>
      <geom name="fridge_left" type="box" pos="-0.35 0 0.9" size="0.03 0.35 0.9" material="steel"/>
      <geom name="fridge_right" type="box" pos="0.35 0 0.9" size="0.03 0.35 0.9" material="steel"/>
      <geom name="fridge_top" type="box" pos="0 0 1.77" size="0.38 0.35 0.03" material="steel"/>
      <geom name="fridge_bottom" type="box" pos="0 0 0.06" size="0.38 0.35 0.06" material="steel_dark"/>
      <geom name="fridge_inner_back" type="box" pos="0 0.28 0.95" size="0.32 0.01 0.8" material="fridge_inner"/>
      <geom name="fridge_inner_l" type="box" pos="-0.31 0 0.95" size="0.01 0.3 0.8" material="fridge_inner"/>
      <geom name="fridge_inner_r" type="box" pos="0.31 0 0.95" size="0.01 0.3 0.8" material="fridge_inner"/>
      <geom name="fridge_shelf1" type="box" pos="0 0 0.55" size="0.32 0.3 0.008" material="glass"/>
      <geom name="fridge_shelf2" type="box" pos="0 0 0.95" size="0.32 0.3 0.008" material="glass"/>
      <geom name="fridge_shelf3" type="box" pos="0 0 1.35" size="0.32 0.3 0.008" material="glass"/>
      <geom name="fridge_milk" type="box" pos="-0.18 0.05 1.08" size="0.05 0.05 0.12" material="white"/>
      <geom name="fridge_juice" type="box" pos="-0.05 0.08 1.08" size="0.05 0.05 0.12" material="orange"/>
      <geom name="fridge_bottle1" type="cylinder" pos="0.12 0.0 1.09" size="0.035 0.13" material="green"/>
      <geom name="fridge_bottle2" type="cylinder" pos="0.22 0.05 1.09" size="0.035 0.13" material="green"/>
      <geom name="fridge_tomato1" type="sphere" pos="-0.15 -0.05 0.61" size="0.05" material="red"/>
      <geom name="fridge_tomato2" type="sphere" pos="-0.04 -0.02 0.61" size="0.05" material="red"/>
      <geom name="fridge_cheese" type="box" pos="0.15 0.0 0.6" size="0.1 0.07 0.04" material="yellow"/>
      <geom name="fridge_pot" type="cylinder" pos="0.0 0.05 1.45" size="0.12 0.09" material="blue"/>
      <body name="fridge_door" pos="0.38 -0.36 0">
        <joint name="fridge_hinge" type="hinge" axis="0 0 1" range="0 2.0"/>
        <geom name="fridge_door_panel" type="box" pos="-0.38 -0.03 0.92" size="0.38 0.03 0.86" material="steel"/>
        <geom name="fridge_door_liner" type="box" pos="-0.38 0.01 0.92" size="0.33 0.01 0.78" material="fridge_inner"/>
        <geom name="fridge_door_handle" type="box" pos="-0.70 -0.09 1.05" size="0.015 0.02 0.3" material="steel_dark"/>
        <geom name="fridge_door_rack1" type="box" pos="-0.38 0.05 0.7" size="0.3 0.03 0.04" material="glass"/>
        <geom name="fridge_door_rack2" type="box" pos="-0.38 0.05 1.2" size="0.3 0.03 0.04" material="glass"/>
      </body>
    </body>

    <!-- counter with the Franka Kitchen hinged cabinet on the wall above it; the cabinet's contents are ours -->
    <geom name="counter_base" type="box" pos="3.4 4.7 0.44" size="0.5 0.3 0.44" material="counter"/>
    <geom name="counter_top" type="box" pos="3.4 4.68 0.9" size="0.52 0.32 0.02" material="counter_top"/>
    <body name="cabinet_mount" pos="3.4 4.68 1.5">
      <geom name="cabinet_inner_back" type="box" pos="0 0.255 0" size="0.36 0.004 0.16" material="cream"/>
      <geom name="cabinet_plate1" type="cylinder" pos="-0.2 0.05 -0.155" size="0.12 0.006" material="white"/>
      <geom name="cabinet_plate2" type="cylinder" pos="-0.2 0.05 -0.142" size="0.12 0.006" material="white"/>
      <geom name="cabinet_plate3" type="cylinder" pos="-0.2 0.05 -0.129" size="0.12 0.006" material="white"/>
      <geom name="cabinet_cup1" type="cylinder" pos="0.12 0.0 -0.11" size="0.04 0.05" material="red"/>
      <geom name="cabinet_cup2" type="cylinder" pos="0.25 0.05 -0.11" size="0.04 0.05" material="yellow"/>
      <geom name="cabinet_jar" type="cylinder" pos="0.2 0.05 0.08" size="0.06 0.08" material="orange"/>
      <geom name="cabinet_box" type="box" pos="-0.2 0.05 0.07" size="0.1 0.06 0.09" material="green"/>
    </body>

    <!-- the room door in the east wall: hinged on its south edge, it swings out into the corridor -->
    <body name="room_door" pos="6.02 2.0 0">
      <joint name="door_hinge" type="hinge" axis="0 0 -1" range="0 1.9"/>
      <geom name="room_door_panel" type="box" pos="0 0.45 1.04" size="0.02 0.44 1.04" material="wood_door"/>
      <geom name="room_door_knob_in" type="sphere" pos="-0.05 0.8 1.0" size="0.03" material="steel"/>
      <geom name="room_door_knob_out" type="sphere" pos="0.05 0.8 1.0" size="0.03" material="steel"/>
      <geom name="room_door_inset1" type="box" pos="-0.025 0.45 1.5" size="0.005 0.32 0.38" material="trim"/>
      <geom name="room_door_inset2" type="box" pos="-0.025 0.45 0.5" size="0.005 0.32 0.3" material="trim"/>
    </body>

    <!-- the mobile base: planar joints carry the Fetch body that scene.py grafts in here -->
    <body name="robot" pos="0 0 0">
      <inertial pos="0 0 0" mass="1" diaginertia="0.1 0.1 0.1"/>
      <joint name="robot_x" type="slide" axis="1 0 0"/>
      <joint name="robot_y" type="slide" axis="0 1 0"/>
      <joint name="robot_yaw" type="hinge" axis="0 0 1"/>
    </body>
  </worldbody>
</mujoco>
