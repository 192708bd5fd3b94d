<!-- Bottle sorting: three bottles (two kinds) and two bins. Bottle poses (free joints) and bin
     poses (mocap) are randomised from the seed at reset. -->
<mujoco model="station-bottles">
  <include file="common.xml"/>
  <include file="table.xml"/>
  <include file="panda.xml"/>
  <include file="hand_io.xml"/>
  <!-- The task config (sim::task): lighting, materials, distractors; after the robot and before
       the task objects, so qpos holds the arm first and the task objects last. -->
  <include file="task.xml"/>
  <worldbody>
    <body name="bottle_a" pos="0.45 -0.15 0.1">
      <freejoint name="bottle_a_free"/>
      <geom name="bottle_a_body" class="object" type="cylinder" size="0.032 0.08" mass="0.25" rgba="0.2 0.6 0.3 0.9"/>
      <geom name="bottle_a_neck" class="object" type="capsule" size="0.012 0.02" pos="0 0 0.1" mass="0.02" rgba="0.2 0.6 0.3 0.9"/>
    </body>
    <body name="bottle_b" pos="0.55 -0.05 0.1">
      <freejoint name="bottle_b_free"/>
      <geom name="bottle_b_body" class="object" type="cylinder" size="0.032 0.08" mass="0.25" rgba="0.2 0.6 0.3 0.9"/>
      <geom name="bottle_b_neck" class="object" type="capsule" size="0.012 0.02" pos="0 0 0.1" mass="0.02" rgba="0.2 0.6 0.3 0.9"/>
    </body>
    <body name="bottle_c" pos="0.5 -0.25 0.09">
      <freejoint name="bottle_c_free"/>
      <geom name="bottle_c_body" class="object" type="cylinder" size="0.035 0.07" mass="0.2" rgba="0.75 0.75 0.8 0.9"/>
      <geom name="bottle_c_neck" class="object" type="capsule" size="0.012 0.02" pos="0 0 0.09" mass="0.02" rgba="0.75 0.75 0.8 0.9"/>
    </body>
    <body name="bin_green" mocap="true" pos="0.4 0.3 0">
      <geom class="world" type="box" size="0.09 0.09 0.005" pos="0 0 0.005" rgba="0.2 0.6 0.3 1"/>
      <geom class="world" type="box" size="0.005 0.09 0.05" pos="0.085 0 0.055" rgba="0.2 0.6 0.3 1"/>
      <geom class="world" type="box" size="0.005 0.09 0.05" pos="-0.085 0 0.055" rgba="0.2 0.6 0.3 1"/>
      <geom class="world" type="box" size="0.09 0.005 0.05" pos="0 0.085 0.055" rgba="0.2 0.6 0.3 1"/>
      <geom class="world" type="box" size="0.09 0.005 0.05" pos="0 -0.085 0.055" rgba="0.2 0.6 0.3 1"/>
    </body>
    <body name="bin_clear" mocap="true" pos="0.62 0.3 0">
      <geom class="world" type="box" size="0.09 0.09 0.005" pos="0 0 0.005" rgba="0.7 0.7 0.75 1"/>
      <geom class="world" type="box" size="0.005 0.09 0.05" pos="0.085 0 0.055" rgba="0.7 0.7 0.75 1"/>
      <geom class="world" type="box" size="0.005 0.09 0.05" pos="-0.085 0 0.055" rgba="0.7 0.7 0.75 1"/>
      <geom class="world" type="box" size="0.09 0.005 0.05" pos="0 0.085 0.055" rgba="0.7 0.7 0.75 1"/>
      <geom class="world" type="box" size="0.09 0.005 0.05" pos="0 -0.085 0.055" rgba="0.7 0.7 0.75 1"/>
    </body>
  </worldbody>
</mujoco>
