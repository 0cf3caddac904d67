<!-- Shared materials and textures for weldcell scenes (include from a scene's <mujoco>). -->
<mujoco>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".20 .22 .25" rgb2=".24 .26 .29" width="300" height="300" mark="edge" markrgb=".3 .32 .35"/>
    <material name="floor" texture="grid" texrepeat="4 4" reflectance="0"/>
    <material name="wall" rgba=".45 .47 .50 1"/>
    <material name="obstacle" rgba=".80 .35 .20 1"/>
    <!-- Robots: the class default "robot", and one colour each for the bundled scenes' robots.
         Trails, markers and plots draw a robot in its own colour (apart from the obstacles' orange
         and the seams' yellow, white and green). -->
    <material name="robot" rgba=".20 .55 .95 1"/>
    <material name="robot_blue" rgba=".20 .55 .95 1"/>
    <material name="robot_magenta" rgba=".85 .30 .80 1"/>
    <material name="robot_teal" rgba=".10 .70 .75 1"/>
    <material name="arc_site" rgba=".95 .85 .20 1"/>
  </asset>
</mujoco>
