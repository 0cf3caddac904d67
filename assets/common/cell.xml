<!-- The cell itself: physics options, floor, the four walls of the workspace [-1, 1]^2 m and the
     top-down camera. Robots and obstacles collide with walls (contype/conaffinity 1); the floor
     never collides, the cell is planar. -->
<mujoco>
  <option timestep="0.01" gravity="0 0 0" integrator="Euler"/>
  <default>
    <geom condim="1" contype="1" conaffinity="1"/>
    <default class="robot">
      <joint type="slide" damping="0" armature="0" limited="false"/>
      <geom type="sphere" material="robot" mass="1"/>
      <motor ctrlrange="-1 1" ctrllimited="true" gear="1"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" diffuse=".6 .6 .6"/>
    <camera name="top" pos="0 0 2" xyaxes="1 0 0 0 1 0" projection="orthographic" fovy="2.2"/>
    <geom name="floor" type="plane" size="1.1 1.1 .1" material="floor" contype="0" conaffinity="0"/>
    <geom name="wall_east" type="box" pos=" 1.05 0 .05" size=".05 1.1 .05" material="wall"/>
    <geom name="wall_west" type="box" pos="-1.05 0 .05" size=".05 1.1 .05" material="wall"/>
    <geom name="wall_north" type="box" pos="0  1.05 .05" size="1.0 .05 .05" material="wall"/>
    <geom name="wall_south" type="box" pos="0 -1.05 .05" size="1.0 .05 .05" material="wall"/>
  </worldbody>
</mujoco>
