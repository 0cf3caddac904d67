<!-- weldcell scene "paper_b": the layout of Fig. 2B: the same robots and arcs, the obstacles moved onto robot_0's and robot_2's ways to their first arcs.
     3 robots (radius 0.01 m), 4 straight arcs, 2 cylinder obstacles (radius 0.08 m), as in
     Xu & Chen 2021, section 4. Edit freely: copy a robot body (and rename its joints and
     motors), an obstacle geom, or an arc's two sites, and the task finds them by name. -->
<mujoco model="weldcell_paper_b">
  <include file="common/visual.xml"/>
  <include file="common/materials.xml"/>
  <include file="common/cell.xml"/>

  <worldbody>
    <!-- Robots: a body "robot_ID" with slide joints along x and y and a sphere geom. -->
    <body name="robot_0" pos="-0.75 -0.75 0.02" childclass="robot">
      <joint name="robot_0_x" axis="1 0 0"/>
      <joint name="robot_0_y" axis="0 1 0"/>
      <geom name="robot_0" size="0.01" material="robot_blue"/>
    </body>
    <body name="robot_1" pos="0.0 -0.8 0.02" childclass="robot">
      <joint name="robot_1_x" axis="1 0 0"/>
      <joint name="robot_1_y" axis="0 1 0"/>
      <geom name="robot_1" size="0.01" material="robot_magenta"/>
    </body>
    <body name="robot_2" pos="0.75 -0.75 0.02" childclass="robot">
      <joint name="robot_2_x" axis="1 0 0"/>
      <joint name="robot_2_y" axis="0 1 0"/>
      <geom name="robot_2" size="0.01" material="robot_teal"/>
    </body>

    <!-- Obstacles: cylinders "obstacle_ID"; the first size is the radius D_m. -->
    <geom name="obstacle_0" type="cylinder" size="0.08 0.05" pos="-0.68 -0.55 0.05" material="obstacle"/>
    <geom name="obstacle_1" type="cylinder" size="0.08 0.05" pos="0.68 -0.55 0.05" material="obstacle"/>

    <!-- Arcs: a seam from site "arc_ID_start" to site "arc_ID_end". -->
    <site name="arc_1_start" pos="-0.6 -0.35 0.02" size="0.015" material="arc_site"/>
    <site name="arc_1_end"   pos="-0.6  0.0  0.02" size="0.015" material="arc_site"/>
    <site name="arc_2_start" pos="-0.15 -0.4 0.02" size="0.015" material="arc_site"/>
    <site name="arc_2_end"   pos=" 0.2  -0.4 0.02" size="0.015" material="arc_site"/>
    <site name="arc_3_start" pos=" 0.6 -0.35 0.02" size="0.015" material="arc_site"/>
    <site name="arc_3_end"   pos=" 0.6  0.0  0.02" size="0.015" material="arc_site"/>
    <site name="arc_4_start" pos="-0.4  0.45 0.02" size="0.015" material="arc_site"/>
    <site name="arc_4_end"   pos=" 0.0  0.65 0.02" size="0.015" material="arc_site"/>
  </worldbody>

  <actuator>
    <!-- Force motors u in [-1, 1] N on each slide joint: eq. (1) with mass 1 kg. -->
    <motor name="robot_0_x" joint="robot_0_x" class="robot"/>
    <motor name="robot_0_y" joint="robot_0_y" class="robot"/>
    <motor name="robot_1_x" joint="robot_1_x" class="robot"/>
    <motor name="robot_1_y" joint="robot_1_y" class="robot"/>
    <motor name="robot_2_x" joint="robot_2_x" class="robot"/>
    <motor name="robot_2_y" joint="robot_2_y" class="robot"/>
  </actuator>
</mujoco>
