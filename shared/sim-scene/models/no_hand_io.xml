<!-- Stands in for hand_io.xml in the arm-only model. -->
<mujoco>
  <contact/>
</mujoco>
