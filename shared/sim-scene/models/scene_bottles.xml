<!-- Bottle sorting (the paper's recycling task): a plastic bottle lies on its side on the table
     (the conveyor's place) and goes upright into a free slot of a four-slot rack. Which slots
     already hold a bottle is drawn from the seed at reset (sim_scene::instance: the occupants are
     mocap bodies, moved with the rack into their slots or parked under the table); at least one
     slot is always free. The bottle (free joint) and the rack (mocap) are randomised too. -->
<mujoco model="station-bottles">
  <include file="common.xml"/>
  <include file="table.xml"/>
  <include file="panda.xml"/>
  <include file="hand_io.xml"/>
  <!-- The task config (sim::task): lighting, materials, distractors; after the robot and before
       the task objects, so qpos holds the arm first and the task objects last. -->
  <include file="task.xml"/>
  <!-- MuJoCo's soft friction lets an object held by friction creep out of a grasp (a bottle
       pinched by its neck held 6 s, then slid out and fell): the no-slip pass removes that. -->
  <option noslip_iterations="5"/>
  <worldbody>
    <!-- 6.4 cm across, 20 cm long with its neck, 250 g: partly filled. Lying along x. -->
    <body name="bottle" pos="0.5 -0.15 0.032" quat="0.70710678 0 0.70710678 0">
      <freejoint name="bottle_free"/>
      <geom name="bottle_body" class="object" type="cylinder" size="0.032 0.08" mass="0.23" rgba="0.2 0.6 0.3 0.9"/>
      <!-- The neck: no torsional friction (condim 3), so that a bottle pinched by its neck turns
           about the pinch as on two fingertips' small patches (with it, and no slip, it could
           not swing upright). -->
      <geom name="bottle_neck" class="object" condim="3" type="capsule" size="0.012 0.02" pos="0 0 0.1" mass="0.02" rgba="0.2 0.6 0.3 0.9"/>
    </body>
    <!-- Four slots in a row along x, 7.6 cm square inside (6 mm wider than the bottle), walls
         7 cm high on a 5 mm floor; the sites mark each slot's centre on the floor. -->
    <body name="rack" mocap="true" pos="0.5 0.3 0">
      <geom name="rack_floor" class="world" type="box" size="0.167 0.044 0.0025" pos="0 0 0.0025" rgba="0.35 0.35 0.4 1"/>
      <geom name="rack_wall_py" class="world" type="box" size="0.167 0.003 0.035" pos="0 0.041 0.04" rgba="0.35 0.35 0.4 1"/>
      <geom name="rack_wall_ny" class="world" type="box" size="0.167 0.003 0.035" pos="0 -0.041 0.04" rgba="0.35 0.35 0.4 1"/>
      <geom name="rack_divider_0" class="world" type="box" size="0.003 0.038 0.035" pos="-0.164 0 0.04" rgba="0.35 0.35 0.4 1"/>
      <geom name="rack_divider_1" class="world" type="box" size="0.003 0.038 0.035" pos="-0.082 0 0.04" rgba="0.35 0.35 0.4 1"/>
      <geom name="rack_divider_2" class="world" type="box" size="0.003 0.038 0.035" pos="0.0 0 0.04" rgba="0.35 0.35 0.4 1"/>
      <geom name="rack_divider_3" class="world" type="box" size="0.003 0.038 0.035" pos="0.082 0 0.04" rgba="0.35 0.35 0.4 1"/>
      <geom name="rack_divider_4" class="world" type="box" size="0.003 0.038 0.035" pos="0.164 0 0.04" rgba="0.35 0.35 0.4 1"/>
      <site name="rack_slot_0" pos="-0.123 0 0.005" size="0.01" group="4"/>
      <site name="rack_slot_1" pos="-0.041 0 0.005" size="0.01" group="4"/>
      <site name="rack_slot_2" pos="0.041 0 0.005" size="0.01" group="4"/>
      <site name="rack_slot_3" pos="0.123 0 0.005" size="0.01" group="4"/>
    </body>
    <!-- The bottles already in the rack, standing in their slots (parked when a slot is free). -->
    <body name="occupant_0" mocap="true" pos="0.377 0.3 0.085">
      <geom class="world" type="cylinder" size="0.032 0.08" rgba="0.75 0.75 0.8 0.9"/>
      <geom class="world" type="capsule" size="0.012 0.02" pos="0 0 0.1" rgba="0.75 0.75 0.8 0.9"/>
    </body>
    <body name="occupant_1" mocap="true" pos="0.459 0.3 0.085">
      <geom class="world" type="cylinder" size="0.032 0.08" rgba="0.75 0.75 0.8 0.9"/>
      <geom class="world" type="capsule" size="0.012 0.02" pos="0 0 0.1" rgba="0.75 0.75 0.8 0.9"/>
    </body>
    <body name="occupant_2" mocap="true" pos="0.541 0.3 0.085">
      <geom class="world" type="cylinder" size="0.032 0.08" rgba="0.75 0.75 0.8 0.9"/>
      <geom class="world" type="capsule" size="0.012 0.02" pos="0 0 0.1" rgba="0.75 0.75 0.8 0.9"/>
    </body>
    <body name="occupant_3" mocap="true" pos="0.623 0.3 0.085">
      <geom class="world" type="cylinder" size="0.032 0.08" rgba="0.75 0.75 0.8 0.9"/>
      <geom class="world" type="capsule" size="0.012 0.02" pos="0 0 0.1" rgba="0.75 0.75 0.8 0.9"/>
    </body>
  </worldbody>
</mujoco>
