<!-- The arm alone on the table (hand.xml and hand_io.xml are empty for this model). -->
<mujoco model="station-arm">
  <include file="common.xml"/>
  <include file="table.xml"/>
  <include file="panda.xml"/>
  <include file="task.xml"/>
</mujoco>
