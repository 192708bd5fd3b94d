<!-- Shared options and default classes of every sim scene (included first by each scene).
     Contact bitmasks: robot geoms contype=2 conaffinity=1 (the robot never collides with itself,
     which also keeps the fingers from colliding with each other), world and objects contype=1
     conaffinity=3 (they collide with each other and with the robot). -->
<mujoco>
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <size memory="8M"/>
  <visual>
    <!-- Offscreen rendering (sim cameras, Mesa llvmpipe on the CPU): no multisampling, no shadow
         map (the defaults cost ~10x); the offscreen buffer bounds a sim camera's width x height. -->
    <quality offsamples="0" shadowsize="0"/>
    <global offwidth="1280" offheight="960"/>
  </visual>
  <default>
    <default class="panda">
      <joint armature="0.1" damping="1" axis="0 0 1" range="-2.8973 2.8973"/>
      <motor ctrlrange="-87 87"/>
      <geom type="capsule" contype="2" conaffinity="1" rgba="0.92 0.92 0.93 1" group="1"/>
      <default class="panda_wrist">
        <motor ctrlrange="-12 12"/>
      </default>
    </default>
    <default class="hand">
      <joint armature="0.001" damping="0.05" axis="-1 0 0"/>
      <motor ctrlrange="-1 1"/>
      <geom type="capsule" contype="2" conaffinity="1" rgba="0.25 0.25 0.28 1" group="1"
            friction="1.2 0.02 0.001"/>
      <site type="sphere" size="0.012" rgba="0.9 0.2 0.2 0.3" group="4"/>
      <default class="hand_abd">
        <joint axis="0 1 0" range="-0.35 0.35"/>
        <motor ctrlrange="-0.5 0.5"/>
      </default>
      <default class="pad">
        <!-- Soft fingertip pad: slower, more compliant contact than the rigid links. -->
        <geom type="sphere" size="0.0095" rgba="0.85 0.55 0.45 1"
              solref="0.01 1" solimp="0.8 0.95 0.004 0.5 2" friction="1.5 0.02 0.002"/>
      </default>
    </default>
    <default class="world">
      <geom contype="1" conaffinity="3" friction="1 0.005 0.0001"/>
    </default>
    <default class="object">
      <geom contype="1" conaffinity="3" friction="1 0.005 0.0001" condim="4"/>
    </default>
  </default>
  <!-- Every texture a task config may choose (sim::task), in every model, so that all seeds'
       models share one texture layout and a renderer keeps its GPU textures across seeds. They
       are light grey: the task config's material rgba tints them (the materials "table" and
       "floor" live in the generated task.xml). -->
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.86 0.86 0.86" rgb2="1 1 1"/>
    <texture name="tiles" type="2d" builtin="flat" width="256" height="256"
             rgb1="1 1 1" mark="edge" markrgb="0.55 0.55 0.55"/>
    <texture name="speckle" type="2d" builtin="flat" width="256" height="256"
             rgb1="1 1 1" mark="random" random="0.08" markrgb="0.6 0.6 0.6"/>
    <texture name="mat" type="2d" builtin="flat" width="256" height="256"
             rgb1="1 1 1" mark="edge" markrgb="0.8 0.8 0.8"/>
  </asset>
</mujoco>
