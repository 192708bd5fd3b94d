<!-- Battery insertion: an AA-sized cell lying on the table and a holder with a slot 1 mm wider
     than the cell on each side. Two spring latches along the slot's top edges stand 0.5 mm into
     the cell's way: a cell set down in the slot rests on them, and only a push (3 to 4 N, the
     paper's final "punch") snaps it past them onto the slot floor, where they keep it. The cell
     (free joint) and the holder (mocap, the latches with it) are randomised from the seed. -->
<mujoco model="station-battery">
  <include file="common.xml"/>
  <include file="table.xml"/>
  <include file="panda.xml"/>
  <include file="hand_io.xml"/>
  <!-- The task config (sim::task): lighting, materials, distractors; after the robot and before
       the task objects, so qpos holds the arm first and the task objects last. -->
  <include file="task.xml"/>
  <worldbody>
    <!-- The holder's floor reaches 2 cm down into the table (fixed bodies do not collide), so
         that a cell that hits it hard is pushed back up, never out through its underside. -->
    <body name="battery" pos="0.5 -0.1 0.0075">
      <freejoint name="battery_free"/>
      <geom name="battery_c" class="object" type="capsule" size="0.007 0.018" quat="1 0 1 0" mass="0.023" rgba="0.15 0.15 0.15 1"/>
    </body>
    <body name="holder" mocap="true" pos="0.5 0.2 0">
      <geom name="holder_floor" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="box" size="0.04 0.034 0.014" pos="0 0 -0.006" rgba="0.8 0.3 0.1 1"/>
      <geom name="holder_wall_px" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="box" size="0.0165 0.034 0.012" pos="0.0245 0 0.02" rgba="0.8 0.3 0.1 1"/>
      <geom name="holder_wall_nx" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="box" size="0.0165 0.034 0.012" pos="-0.0245 0 0.02" rgba="0.8 0.3 0.1 1"/>
      <geom name="holder_wall_py" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="box" size="0.008 0.004 0.012" pos="0 0.030 0.02" rgba="0.8 0.3 0.1 1"/>
      <geom name="holder_wall_ny" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="box" size="0.008 0.004 0.012" pos="0 -0.030 0.02" rgba="0.8 0.3 0.1 1"/>
      <!-- The holder's and the latches' contacts win over the cell's (priority) and are stiff
           (solref: a 2 ms time constant, the least a 1 ms step allows; solimp up to 0.99): with
           MuJoCo's default softness a 23 g cell snapping past the latches sank 1.4 cm into the
           floor and bounced back out of the slot, now 1.6 mm.
           The latches: smooth steel rods (their own low friction wins too) on slide joints
           preloaded 3 N against their stops (stiff stops: solreflimit); a cell passes them under a
           push of 3 to 4 N (services/sim/tests/battery.rs). Rod centres 8.5 mm from the slot's
           axis (their surfaces at 6.5 mm: the cell's radius is 7), their undersides 1.5 mm above
           the top of a seated cell. -->
      <body name="latch_px" pos="0.0085 0 0.0255">
        <joint name="latch_px_slide" axis="1 0 0" type="slide" range="0 0.003" stiffness="1500" springref="-0.002" damping="2" armature="0.01" solreflimit="0.002 1"/>
        <geom name="latch_px_rod" contype="1" conaffinity="3" type="capsule" size="0.002 0.02" quat="1 1 0 0" mass="0.005"
                  friction="0.2 0.005 0.0001" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" rgba="0.75 0.75 0.78 1"/>
      </body>
      <body name="latch_nx" pos="-0.0085 0 0.0255">
        <joint name="latch_nx_slide" axis="-1 0 0" type="slide" range="0 0.003" stiffness="1500" springref="-0.002" damping="2" armature="0.01" solreflimit="0.002 1"/>
        <geom name="latch_nx_rod" contype="1" conaffinity="3" type="capsule" size="0.002 0.02" quat="1 1 0 0" mass="0.005"
                  friction="0.2 0.005 0.0001" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" rgba="0.75 0.75 0.78 1"/>
      </body>
    </body>
  </worldbody>
</mujoco>
