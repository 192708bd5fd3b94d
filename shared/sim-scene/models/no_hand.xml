<!-- Stands in for hand.xml in the arm-only model (MuJoCo refuses an empty include). -->
<mujoco>
  <include file="wrist_cameras.xml"/>
  <site name="no_hand" size="0.001" group="4"/>
</mujoco>
