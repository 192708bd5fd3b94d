<!-- The 16-DoF, 20-joint hand, mounted on the Panda flange (included inside body hand_mount).
     Palm frame: z out of the flange, fingers along +z, palm face +y (fingers curl toward +y),
     index on the +x (radial) side. Four fingers with abduction (axis y), MCP, PIP and DIP flexion
     (axis -x, positive = curl); the DIP follows the PIP through an equality joint constraint
     (hand_io.xml), so it is not actuated. The thumb has 4 actuated joints: CMC rotation about the
     palm's long axis (the opposition axis: 0 = beside the palm, 1.6 = in front of it), CMC flexion,
     MCP and IP, the last three about one axis normal to the metacarpal. Capsule links, soft
     spherical pads and a touch site per fingertip. Every body has gravcomp="1": the arm's own
     gravity compensation carries the hand as its configured load. -->
<mujoco>
  <include file="wrist_cameras.xml"/>
  <body name="palm" childclass="hand" gravcomp="1">
    <inertial mass="0.45" pos="0 0 0.05" diaginertia="0.0006 0.0005 0.0003"/>
    <geom name="palm_c" type="box" size="0.045 0.015 0.05" pos="0 0 0.05"/>
    <geom name="wrist_c" type="cylinder" size="0.035 0.005" pos="0 0 0.005" contype="0" conaffinity="0"/>
    <site name="palm_center" pos="0 0.02 0.06" size="0.005"/>
    <body name="index_proximal" pos="0.033 0 0.1" gravcomp="1">
      <inertial mass="0.025" pos="0 0 0.0225" diaginertia="5e-6 5e-6 1e-6"/>
      <joint name="index_abd" class="hand_abd"/>
      <joint name="index_mcp" range="-0.2 1.6"/>
      <geom name="index_proximal_c" fromto="0 0 0 0 0 0.045" size="0.009"/>
      <body name="index_middle" pos="0 0 0.045" gravcomp="1">
        <inertial mass="0.015" pos="0 0 0.0135" diaginertia="2e-6 2e-6 5e-7"/>
        <joint name="index_pip" range="0 1.7"/>
        <geom name="index_middle_c" fromto="0 0 0 0 0 0.027" size="0.0085"/>
        <body name="index_distal" pos="0 0 0.027" gravcomp="1">
          <inertial mass="0.01" pos="0 0 0.0100" diaginertia="1e-6 1e-6 3e-7"/>
          <joint name="index_dip" range="0 1.7"/>
          <geom name="index_distal_c" fromto="0 0 0 0 0 0.0120" size="0.008"/>
          <geom name="index_pad" class="pad" pos="0 0.001 0.0120"/>
          <site name="index_tip" pos="0 0.001 0.0120"/>
        </body>
      </body>
    </body>
    <body name="middle_proximal" pos="0.011 0 0.104" gravcomp="1">
      <inertial mass="0.025" pos="0 0 0.0245" diaginertia="5e-6 5e-6 1e-6"/>
      <joint name="middle_abd" class="hand_abd"/>
      <joint name="middle_mcp" range="-0.2 1.6"/>
      <geom name="middle_proximal_c" fromto="0 0 0 0 0 0.049" size="0.009"/>
      <body name="middle_middle" pos="0 0 0.049" gravcomp="1">
        <inertial mass="0.015" pos="0 0 0.0150" diaginertia="2e-6 2e-6 5e-7"/>
        <joint name="middle_pip" range="0 1.7"/>
        <geom name="middle_middle_c" fromto="0 0 0 0 0 0.03" size="0.0085"/>
        <body name="middle_distal" pos="0 0 0.03" gravcomp="1">
          <inertial mass="0.01" pos="0 0 0.0105" diaginertia="1e-6 1e-6 3e-7"/>
          <joint name="middle_dip" range="0 1.7"/>
          <geom name="middle_distal_c" fromto="0 0 0 0 0 0.0126" size="0.008"/>
          <geom name="middle_pad" class="pad" pos="0 0.001 0.0126"/>
          <site name="middle_tip" pos="0 0.001 0.0126"/>
        </body>
      </body>
    </body>
    <body name="ring_proximal" pos="-0.011 0 0.101" gravcomp="1">
      <inertial mass="0.025" pos="0 0 0.0230" diaginertia="5e-6 5e-6 1e-6"/>
      <joint name="ring_abd" class="hand_abd"/>
      <joint name="ring_mcp" range="-0.2 1.6"/>
      <geom name="ring_proximal_c" fromto="0 0 0 0 0 0.046" size="0.009"/>
      <body name="ring_middle" pos="0 0 0.046" gravcomp="1">
        <inertial mass="0.015" pos="0 0 0.0140" diaginertia="2e-6 2e-6 5e-7"/>
        <joint name="ring_pip" range="0 1.7"/>
        <geom name="ring_middle_c" fromto="0 0 0 0 0 0.028" size="0.0085"/>
        <body name="ring_distal" pos="0 0 0.028" gravcomp="1">
          <inertial mass="0.01" pos="0 0 0.0100" diaginertia="1e-6 1e-6 3e-7"/>
          <joint name="ring_dip" range="0 1.7"/>
          <geom name="ring_distal_c" fromto="0 0 0 0 0 0.0120" size="0.008"/>
          <geom name="ring_pad" class="pad" pos="0 0.001 0.0120"/>
          <site name="ring_tip" pos="0 0.001 0.0120"/>
        </body>
      </body>
    </body>
    <body name="little_proximal" pos="-0.033 0 0.094" gravcomp="1">
      <inertial mass="0.025" pos="0 0 0.0190" diaginertia="5e-6 5e-6 1e-6"/>
      <joint name="little_abd" class="hand_abd"/>
      <joint name="little_mcp" range="-0.2 1.6"/>
      <geom name="little_proximal_c" fromto="0 0 0 0 0 0.038" size="0.009"/>
      <body name="little_middle" pos="0 0 0.038" gravcomp="1">
        <inertial mass="0.015" pos="0 0 0.0110" diaginertia="2e-6 2e-6 5e-7"/>
        <joint name="little_pip" range="0 1.7"/>
        <geom name="little_middle_c" fromto="0 0 0 0 0 0.022" size="0.0085"/>
        <body name="little_distal" pos="0 0 0.022" gravcomp="1">
          <inertial mass="0.01" pos="0 0 0.0090" diaginertia="1e-6 1e-6 3e-7"/>
          <joint name="little_dip" range="0 1.7"/>
          <geom name="little_distal_c" fromto="0 0 0 0 0 0.0108" size="0.008"/>
          <geom name="little_pad" class="pad" pos="0 0.001 0.0108"/>
          <site name="little_tip" pos="0 0.001 0.0108"/>
        </body>
      </body>
    </body>
    <body name="thumb_metacarpal" pos="0.040 0.012 0.018" gravcomp="1">
      <inertial mass="0.03" pos="0.0156 0 0.0156" diaginertia="6e-6 6e-6 1.5e-6"/>
      <joint name="thumb_cmc_rot" axis="0 0 1" range="0 1.6"/>
      <joint name="thumb_cmc_flex" axis="-1 0 1" range="-0.2 0.9"/>
      <geom name="thumb_metacarpal_c" fromto="0 0 0 0.0318 0 0.0318" size="0.0105"/>
      <body name="thumb_proximal" pos="0.0318 0 0.0318" gravcomp="1">
        <inertial mass="0.015" pos="0.0120 0 0.0120" diaginertia="2e-6 2e-6 5e-7"/>
        <joint name="thumb_mcp" axis="-1 0 1" range="-0.1 1.0"/>
        <geom name="thumb_proximal_c" fromto="0 0 0 0.0240 0 0.0240" size="0.009"/>
        <body name="thumb_distal" pos="0.0240 0 0.0240" gravcomp="1">
          <inertial mass="0.01" pos="0.0085 0 0.0085" diaginertia="1e-6 1e-6 3e-7"/>
          <joint name="thumb_ip" axis="-1 0 1" range="-0.1 1.3"/>
          <geom name="thumb_distal_c" fromto="0 0 0 0.0113 0 0.0113" size="0.0085"/>
          <geom name="thumb_pad" class="pad" pos="0.0113 0 0.0113"/>
          <site name="thumb_tip" pos="0.0113 0 0.0113"/>
        </body>
      </body>
    </body>
  </body>
</mujoco>
