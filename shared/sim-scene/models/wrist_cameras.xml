<!-- The two wide-angle wrist cameras (mimic-one: one above, one below the wrist), in the flange
     frame of body hand_mount (included by hand.xml, and by no_hand.xml for the arm-only model):
     z out of the flange along the fingers, +y the palm side. Both look forward along +z, tilted
     20 degrees toward the hand's axis so the fingers and what they grasp are in view.
     wrist_top sits on the back of the hand (-y), image up = away from the palm; wrist_bottom on
     the palm side (+y), image up = toward the hand. MuJoCo cameras look along their -z axis;
     xyaxes gives the image x (right) and y (up) axes in the flange frame. -->
<mujoco>
  <camera name="wrist_top" pos="0 -0.06 0.0" xyaxes="1 0 0 0 -0.940 0.342" fovy="110"/>
  <camera name="wrist_bottom" pos="0 0.06 0.0" xyaxes="1 0 0 0 -0.940 -0.342" fovy="110"/>
</mujoco>
