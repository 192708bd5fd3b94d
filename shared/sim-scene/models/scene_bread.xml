<!-- Bread pick-and-place: a soft-ish loaf on the table and a target basket. The loaf's free joint
     and the basket's mocap pose are randomised from the seed at reset. -->
<mujoco model="station-bread">
  <include file="common.xml"/>
  <include file="table.xml"/>
  <include file="panda.xml"/>
  <include file="hand_io.xml"/>
  <!-- The task config (sim::task): lighting, materials, distractors; after the robot and before
       the task objects, so qpos holds the arm first and the task objects last. -->
  <include file="task.xml"/>
  <worldbody>
    <body name="bread" pos="0.5 -0.1 0.04">
      <freejoint name="bread_free"/>
      <!-- A loaf of ~18 x 10 x 8 cm, 150 g: a box core (the flat bottom it rests on) under an
           ellipsoid crust (the rounded top), both soft (time constant 20 ms, wide impedance
           transition) so fingers sink in a few mm. -->
      <geom name="bread_core" class="object" type="box" size="0.08 0.045 0.03" pos="0 0 -0.01" mass="0.1"
            solref="0.02 1" solimp="0.6 0.95 0.01 0.5 2" rgba="0.8 0.6 0.35 1"/>
      <geom name="bread_crust" class="object" type="ellipsoid" size="0.09 0.05 0.04" mass="0.05"
            solref="0.02 1" solimp="0.6 0.95 0.01 0.5 2" rgba="0.72 0.5 0.28 1"/>
    </body>
    <body name="basket" mocap="true" pos="0.5 0.3 0">
      <geom name="basket_bottom" class="world" type="box" size="0.13 0.09 0.005" pos="0 0 0.005" rgba="0.3 0.45 0.6 1"/>
      <geom name="basket_wall_px" class="world" type="box" size="0.005 0.09 0.04" pos="0.125 0 0.045" rgba="0.3 0.45 0.6 1"/>
      <geom name="basket_wall_nx" class="world" type="box" size="0.005 0.09 0.04" pos="-0.125 0 0.045" rgba="0.3 0.45 0.6 1"/>
      <geom name="basket_wall_py" class="world" type="box" size="0.13 0.005 0.04" pos="0 0.085 0.045" rgba="0.3 0.45 0.6 1"/>
      <geom name="basket_wall_ny" class="world" type="box" size="0.13 0.005 0.04" pos="0 -0.085 0.045" rgba="0.3 0.45 0.6 1"/>
    </body>
  </worldbody>
</mujoco>
