<!-- Battery insertion: an AA-sized cell lying on the table and a holder with a slot 1 mm wider
     than the cell. The cell (free joint) and the holder (mocap) are randomised from the seed. -->
<mujoco model="station-battery">
  <include file="common.xml"/>
  <include file="table.xml"/>
  <include file="panda.xml"/>
  <include file="hand_io.xml"/>
  <!-- The task config (sim::task): lighting, materials, distractors; after the robot and before
       the task objects, so qpos holds the arm first and the task objects last. -->
  <include file="task.xml"/>
  <worldbody>
    <body name="battery" pos="0.5 -0.1 0.0075">
      <freejoint name="battery_free"/>
      <geom name="battery_c" class="object" type="capsule" size="0.007 0.018" quat="1 0 1 0" mass="0.023" rgba="0.15 0.15 0.15 1"/>
    </body>
    <body name="holder" mocap="true" pos="0.5 0.2 0">
      <geom class="world" type="box" size="0.04 0.034 0.004" pos="0 0 0.004" rgba="0.8 0.3 0.1 1"/>
      <geom class="world" type="box" size="0.0165 0.034 0.012" pos="0.0245 0 0.02" rgba="0.8 0.3 0.1 1"/>
      <geom class="world" type="box" size="0.0165 0.034 0.012" pos="-0.0245 0 0.02" rgba="0.8 0.3 0.1 1"/>
      <geom class="world" type="box" size="0.008 0.004 0.012" pos="0 0.030 0.02" rgba="0.8 0.3 0.1 1"/>
      <geom class="world" type="box" size="0.008 0.004 0.012" pos="0 -0.030 0.02" rgba="0.8 0.3 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
