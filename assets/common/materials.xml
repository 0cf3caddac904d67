<!-- Shared materials and textures for weldcell scenes (include from a scene's <mujoco>). -->
<mujoco>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".20 .22 .25" rgb2=".24 .26 .29" width="300" height="300" mark="edge" markrgb=".3 .32 .35"/>
    <material name="floor" texture="grid" texrepeat="4 4" reflectance="0"/>
    <material name="wall" rgba=".45 .47 .50 1"/>
    <material name="obstacle" rgba=".80 .35 .20 1"/>
    <material name="robot" rgba=".20 .60 .95 1"/>
    <material name="arc_site" rgba=".95 .85 .20 1"/>
  </asset>
</mujoco>
