<!-- Arm and hand on an empty table. -->
<mujoco model="station-table">
  <include file="common.xml"/>
  <include file="table.xml"/>
  <include file="panda.xml"/>
  <include file="hand_io.xml"/>
</mujoco>
