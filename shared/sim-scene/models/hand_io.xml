<!-- The hand's actuators, couplings and sensors (top level; hand.xml holds its bodies).
     Torque-controlled: one `motor` per actuated joint (gear 1, tau in Nm), so the hand controller
     closes its own position loop on top, as it would on the tendon-driven hardware. Actuator
     order = HandActuatorCommand.tau_nm order: thumb cmc_rot, cmc_flex, mcp, ip; then index, middle,
     ring, little, each abd, mcp, pip. -->
<mujoco>
  <equality>
    <joint name="index_dip_coupling" joint1="index_dip" joint2="index_pip" polycoef="0 1 0 0 0" solref="0.005 1" solimp="0.95 0.99 0.001"/>
    <joint name="middle_dip_coupling" joint1="middle_dip" joint2="middle_pip" polycoef="0 1 0 0 0" solref="0.005 1" solimp="0.95 0.99 0.001"/>
    <joint name="ring_dip_coupling" joint1="ring_dip" joint2="ring_pip" polycoef="0 1 0 0 0" solref="0.005 1" solimp="0.95 0.99 0.001"/>
    <joint name="little_dip_coupling" joint1="little_dip" joint2="little_pip" polycoef="0 1 0 0 0" solref="0.005 1" solimp="0.95 0.99 0.001"/>
  </equality>
  <actuator>
    <motor class="hand" name="thumb_cmc_rot_motor" joint="thumb_cmc_rot"/>
    <motor class="hand" name="thumb_cmc_flex_motor" joint="thumb_cmc_flex"/>
    <motor class="hand" name="thumb_mcp_motor" joint="thumb_mcp"/>
    <motor class="hand" name="thumb_ip_motor" joint="thumb_ip"/>
    <motor class="hand_abd" name="index_abd_motor" joint="index_abd"/>
    <motor class="hand" name="index_mcp_motor" joint="index_mcp"/>
    <motor class="hand" name="index_pip_motor" joint="index_pip"/>
    <motor class="hand_abd" name="middle_abd_motor" joint="middle_abd"/>
    <motor class="hand" name="middle_mcp_motor" joint="middle_mcp"/>
    <motor class="hand" name="middle_pip_motor" joint="middle_pip"/>
    <motor class="hand_abd" name="ring_abd_motor" joint="ring_abd"/>
    <motor class="hand" name="ring_mcp_motor" joint="ring_mcp"/>
    <motor class="hand" name="ring_pip_motor" joint="ring_pip"/>
    <motor class="hand_abd" name="little_abd_motor" joint="little_abd"/>
    <motor class="hand" name="little_mcp_motor" joint="little_mcp"/>
    <motor class="hand" name="little_pip_motor" joint="little_pip"/>
  </actuator>
  <sensor>
    <touch name="thumb_touch" site="thumb_tip"/>
    <touch name="index_touch" site="index_tip"/>
    <touch name="middle_touch" site="middle_tip"/>
    <touch name="ring_touch" site="ring_tip"/>
    <touch name="little_touch" site="little_tip"/>
  </sensor>
  <contact>
    <exclude body1="link7" body2="palm"/>
  </contact>
</mujoco>
