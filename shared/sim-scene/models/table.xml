<!-- The table the robot stands on: its top is the plane z = 0 of the world (the robot base frame).
     Its colour, the floor's and the light come from the episode's task config (the materials
     "table" and "floor" and the light "top" are in the generated task.xml, sim::task). -->
<mujoco>
  <worldbody>
    <geom name="floor" class="world" type="plane" size="3 3 0.05" pos="0 0 -0.75" material="floor"/>
    <geom name="table_top" class="world" type="box" size="0.65 0.8 0.02" pos="0.35 0 -0.02" material="table"/>
    <!-- The overhead workspace camera, looking straight down (image up = away from the robot). -->
    <camera name="overhead" pos="0.45 0 1.3" xyaxes="0 -1 0 1 0 0" fovy="60"/>
  </worldbody>
</mujoco>
