<!-- The table the robot stands on: its top is the plane z = 0 of the world (the robot base frame). -->
<mujoco>
  <worldbody>
    <light name="top" pos="0.4 0 1.8" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" class="world" type="plane" size="3 3 0.05" pos="0 0 -0.75" material="floor"/>
    <geom name="table_top" class="world" type="box" size="0.65 0.8 0.02" pos="0.35 0 -0.02" rgba="0.55 0.42 0.3 1"/>
    <!-- The overhead workspace camera, looking straight down (image up = away from the robot). -->
    <camera name="overhead" pos="0.45 0 1.3" xyaxes="0 -1 0 1 0 0" fovy="60"/>
  </worldbody>
</mujoco>
