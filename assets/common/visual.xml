<!-- Shared visual settings: headless offscreen buffer, lighting and a sky-less background. -->
<mujoco>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient=".5 .5 .5" diffuse=".5 .5 .5" specular="0 0 0"/>
    <quality shadowsize="0"/>
    <map znear="0.01"/>
  </visual>
</mujoco>
