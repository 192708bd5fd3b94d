<!-- Battery insertion: an AA-sized cell lying on the table and a holder with a slot 1 mm wider
     than the cell on each side (and 3 mm longer at each end, where a real holder has its
     spring). Two spring latches along the slot's top edges stand 0.5 mm into the cell's way: a
     cell set down (or dropped 2 cm) into the slot rests on them, and only a push (about 1.5 N,
     the paper's final "punch") snaps it past them onto the slot floor, where they keep it. The
     cell (free joint) and the holder (mocap, the latches with it) are randomised from the
     seed. -->
<mujoco model="station-battery">
  <include file="common.xml"/>
  <include file="table.xml"/>
  <include file="panda.xml"/>
  <include file="hand_io.xml"/>
  <!-- The task config (sim::task): lighting, materials, distractors; after the robot and before
       the task objects, so qpos holds the arm first and the task objects last. -->
  <include file="task.xml"/>
  <!-- MuJoCo's soft friction lets a light object held by friction creep out of a grasp (the
       23 g cell pinched end to end slid 4 mm in 2 s and fell): the no-slip pass removes that. -->
  <option noslip_iterations="5"/>
  <worldbody>
    <!-- The holder's floor reaches 2 cm down into the table (fixed bodies do not collide), so
         that a cell that hits it hard is pushed back up, never out through its underside. -->
    <body name="battery" pos="0.5 -0.1 0.0075">
      <freejoint name="battery_free"/>
      <geom name="battery_c" class="object" type="capsule" size="0.007 0.018" quat="1 0 1 0" mass="0.023" condim="6" friction="1 0.02 0.002" rgba="0.15 0.15 0.15 1"/>
    </body>
    <body name="holder" mocap="true" pos="0.5 0.2 0">
      <geom name="holder_floor" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="box" size="0.04 0.036 0.014" pos="0 0 -0.006" rgba="0.8 0.3 0.1 1"/>
      <geom name="holder_wall_px" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="box" size="0.0165 0.036 0.012" pos="0.0245 0 0.02" rgba="0.8 0.3 0.1 1"/>
      <geom name="holder_wall_nx" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="box" size="0.0165 0.036 0.012" pos="-0.0245 0 0.02" rgba="0.8 0.3 0.1 1"/>
      <geom name="holder_wall_py" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="box" size="0.008 0.004 0.012" pos="0 0.032 0.02" rgba="0.8 0.3 0.1 1"/>
      <geom name="holder_wall_ny" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="box" size="0.008 0.004 0.012" pos="0 -0.032 0.02" rgba="0.8 0.3 0.1 1"/>
      <!-- Lead-ins: the side walls' inner top edges rounded (4 mm), so that a cell let go a few
           millimetres off the slot's line slides into it instead of resting on a wall. -->
      <geom name="holder_lead_px" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="capsule" size="0.004 0.032" pos="0.012 0 0.032" quat="1 1 0 0" rgba="0.8 0.3 0.1 1"/>
      <geom name="holder_lead_nx" class="world" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" type="capsule" size="0.004 0.032" pos="-0.012 0 0.032" quat="1 1 0 0" rgba="0.8 0.3 0.1 1"/>
      <!-- The holder's and the latches' contacts win over the cell's (priority) and are stiff
           (solref: a 2 ms time constant, the least a 1 ms step allows; solimp up to 0.99): with
           MuJoCo's default softness a 23 g cell snapping past the latches sank 1.4 cm into the
           floor and bounced back out of the slot, now 1.6 mm.
           The latches: smooth steel rods as long as the slot (their own low friction wins too)
           on slide joints preloaded 1.5 N against their stops (stiff stops: solreflimit); a cell
           passes them under a push of 1.3 to 1.6 N (services/sim/tests/battery.rs). Preloaded
           3 N, the expert's fingertip pushed one end of the cell in while the other stayed on
           them. Rod centres 8.5 mm from the slot's axis (their surfaces at 6.5 mm: the cell's
           radius is 7), their undersides 1.5 mm above the top of a seated cell. -->
      <body name="latch_px" pos="0.0085 0 0.0255">
        <joint name="latch_px_slide" axis="1 0 0" type="slide" range="0 0.003" stiffness="750" springref="-0.002" damping="2" armature="0.01" solreflimit="0.002 1"/>
        <geom name="latch_px_rod" contype="1" conaffinity="3" type="capsule" size="0.002 0.026" quat="1 1 0 0" mass="0.005"
                  friction="0.2 0.005 0.0001" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" rgba="0.75 0.75 0.78 1"/>
      </body>
      <body name="latch_nx" pos="-0.0085 0 0.0255">
        <joint name="latch_nx_slide" axis="-1 0 0" type="slide" range="0 0.003" stiffness="750" springref="-0.002" damping="2" armature="0.01" solreflimit="0.002 1"/>
        <geom name="latch_nx_rod" contype="1" conaffinity="3" type="capsule" size="0.002 0.026" quat="1 1 0 0" mass="0.005"
                  friction="0.2 0.005 0.0001" priority="1" solref="0.002 1" solimp="0.95 0.99 0.001" rgba="0.75 0.75 0.78 1"/>
      </body>
    </body>
  </worldbody>
</mujoco>
