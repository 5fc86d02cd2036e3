<!-- causil lander: a planar rigid lander over flat ground, after Gymnasium's
     LunarLanderContinuous with the paper's changes (legs fixed to the hull, no dispersion,
     one flat ground). Root: slide x, slide z, hinge y; qpos is the hull origin's world x, z
     and pitch. Two thrusters on sites: the main engine along the hull's up axis through its
     centre, the side engines sideways above the centre (so they turn it). The env maps the
     2-d action onto them (src/env/lander.rs); their ranges here only bound the controls.
     Sizes in metres (Gymnasium's pixels / 30); masses as Box2D gives them there (hull
     density 5, legs 1); forces are Gymnasium's impulses per 1/50 s step, as newtons:
     main 13 x 4/30 x 50 = 86.7 N, side 0.6 x 12/30 x 50 = 12 N. -->
<mujoco model="lander">
  <compiler angle="radian" inertiafromgeom="true"/>
  <option timestep="0.005" gravity="0 0 -10" integrator="Euler"/>
  <default>
    <geom contype="1" conaffinity="0" condim="3" friction="0.1 0.005 0.0001"
          solimp="0.9 0.95 0.001" solref="0.02 1"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="40 40 0.1" conaffinity="1" rgba="0.45 0.42 0.38 1"/>
    <geom name="pad" type="box" pos="0 0 0.005" size="2 0.5 0.005" contype="0"
          rgba="0.9 0.8 0.2 1"/>
    <geom name="flag_left" type="cylinder" fromto="-2 0 0 -2 0 1.2" size="0.03" contype="0"
          rgba="0.9 0.9 0.9 1"/>
    <geom name="flag_right" type="cylinder" fromto="2 0 0 2 0 1.2" size="0.03" contype="0"
          rgba="0.9 0.9 0.9 1"/>
    <body name="hull" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="pitch" type="hinge" axis="0 1 0"/>
      <geom name="hull" type="box" pos="0 0 0.117" size="0.567 0.3 0.45" mass="4.82"
            rgba="0.5 0.4 0.9 1"/>
      <geom name="left_leg" type="capsule" fromto="-0.4 0 -0.25 -0.7 0 -0.55" size="0.05"
            mass="0.07" friction="0.2 0.005 0.0001" solref="0.1 1" solmix="1000" rgba="0.3 0.3 0.5 1"/>
      <geom name="right_leg" type="capsule" fromto="0.4 0 -0.25 0.7 0 -0.55" size="0.05"
            mass="0.07" friction="0.2 0.005 0.0001" solref="0.1 1" solmix="1000" rgba="0.3 0.3 0.5 1"/>
      <site name="main_engine" pos="0 0 0"/>
      <site name="side_engines" pos="0 0 0.467"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="main_engine" site="main_engine" gear="0 0 86.67 0 0 0"
           ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="side_engines" site="side_engines" gear="12 0 0 0 0 0"
           ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
