<!-- Franka Emika Panda for bcjax. Derived by hand from the published
     kinematics, limits and dynamic parameters; see README.md beside this file
     for the source of every number and the steps of the derivation. -->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <!-- MJX: Euler (joint damping is integrated implicitly), one constraint
       solver iteration and few line-search steps; no contacts (all geoms have
       contype = conaffinity = 0), so the only constraint rows are joint
       limits. -->
  <option timestep="0.002" integrator="Euler" iterations="1" ls_iterations="4"
          gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <default>
    <joint axis="0 0 1" armature="0.1"/>
    <geom type="capsule" contype="0" conaffinity="0" rgba="0.95 0.95 0.95 1"/>
    <default class="big">
      <joint damping="40"/>
      <position kp="4500" forcerange="-87 87"/>
    </default>
    <default class="small">
      <joint damping="10"/>
      <position kp="2000" forcerange="-12 12"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="1.5 1.5 0.05" rgba="0.3 0.35 0.4 1"/>
    <body name="link0">
      <inertial pos="-0.041018 -0.00014 0.049974" mass="0.629769"
                fullinertia="0.00315 0.00388 0.004285 8.2904e-07 0.00015 8.2299e-06"/>
      <geom type="cylinder" size="0.06 0.07" pos="0 0 0.07"/>
      <body name="link1" pos="0 0 0.333">
        <joint name="joint1" class="big" range="-2.8973 2.8973"/>
        <inertial pos="3.875e-03 2.081e-03 -1.750e-01" mass="4.970684"
                  fullinertia="7.0337e-01 7.0661e-01 9.1170e-03 -1.3900e-04 6.7720e-03 1.9169e-02"/>
        <geom size="0.06" fromto="0 0 -0.263 0 0 -0.05"/>
        <body name="link2" quat="1 -1 0 0">
          <joint name="joint2" class="big" range="-1.7628 1.7628"/>
          <inertial pos="-3.141e-03 -2.872e-02 3.495e-03" mass="0.646926"
                    fullinertia="7.9620e-03 2.8110e-02 2.5995e-02 -3.9250e-03 1.0254e-02 7.0400e-04"/>
          <geom size="0.06" fromto="0 0 -0.06 0 0 0.06"/>
          <geom size="0.06" fromto="0 0 0 0 -0.2 0"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <joint name="joint3" class="big" range="-2.8973 2.8973"/>
            <inertial pos="2.7518e-02 3.9252e-02 -6.6502e-02" mass="3.228604"
                      fullinertia="3.7242e-02 3.6155e-02 1.0830e-02 -4.7610e-03 -1.1396e-02 -1.2805e-02"/>
            <geom size="0.06" fromto="0 0 -0.12 0 0 0"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <joint name="joint4" class="big" range="-3.0718 -0.0698"/>
              <inertial pos="-5.317e-02 1.04419e-01 2.7454e-02" mass="3.587895"
                        fullinertia="2.5853e-02 1.9552e-02 2.8323e-02 7.7960e-03 -1.3320e-03 8.6410e-03"/>
              <geom size="0.06" fromto="0 0 -0.06 0 0 0.06"/>
              <geom size="0.055" fromto="-0.0825 0.1 0 -0.0825 0.25 0"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <joint name="joint5" class="small" range="-2.8973 2.8973"/>
                <inertial pos="-1.1953e-02 4.1065e-02 -3.8437e-02" mass="1.225946"
                          fullinertia="3.5549e-02 2.9474e-02 8.6270e-03 -2.1170e-03 -4.0370e-03 2.2900e-04"/>
                <geom size="0.05" fromto="0 0 -0.26 0 0 -0.05"/>
                <body name="link6" quat="1 1 0 0">
                  <joint name="joint6" class="small" range="-0.0175 3.7525"/>
                  <inertial pos="6.0149e-02 -1.4117e-02 -1.0517e-02" mass="1.666555"
                            fullinertia="1.9640e-03 4.3540e-03 5.4330e-03 1.0900e-04 -1.1580e-03 3.4100e-04"/>
                  <geom size="0.05" fromto="0 0 -0.05 0 0 0.03"/>
                  <geom size="0.04" fromto="0 0 0 0.088 0 0"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <joint name="joint7" class="small" range="-2.8973 2.8973"/>
                    <inertial pos="1.0517e-02 -4.252e-03 6.1597e-02" mass="0.735522"
                              fullinertia="1.2516e-02 1.0027e-02 4.8150e-03 -4.2800e-04 -1.1960e-03 -7.4100e-04"/>
                    <geom size="0.04" fromto="0 0 -0.03 0 0 0.08"/>
                    <!-- hand origin = flange, turned -pi/4 about z -->
                    <body name="hand" pos="0 0 0.107" quat="0.92387953 0 0 -0.38268343">
                      <inertial pos="0 0 0.05" mass="0.73" diaginertia="0.0025 0.0025 0.0017"/>
                      <geom type="box" size="0.03 0.1 0.03" pos="0 0 0.03" rgba="0.9 0.9 0.9 1"/>
                      <geom type="box" size="0.01 0.01 0.025" pos="0 0.04 0.085" rgba="0.2 0.2 0.2 1"/>
                      <geom type="box" size="0.01 0.01 0.025" pos="0 -0.04 0.085" rgba="0.2 0.2 0.2 1"/>
                      <site name="ee" pos="0 0 0" size="0.01" rgba="1 0 0 1"/>
                      <site name="tcp" pos="0 0 0.1034" size="0.005" rgba="0 1 0 1"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="act1" joint="joint1" class="big" ctrlrange="-2.8973 2.8973"/>
    <position name="act2" joint="joint2" class="big" ctrlrange="-1.7628 1.7628"/>
    <position name="act3" joint="joint3" class="big" ctrlrange="-2.8973 2.8973"/>
    <position name="act4" joint="joint4" class="big" ctrlrange="-3.0718 -0.0698"/>
    <position name="act5" joint="joint5" class="small" ctrlrange="-2.8973 2.8973"/>
    <position name="act6" joint="joint6" class="small" ctrlrange="-0.0175 3.7525"/>
    <position name="act7" joint="joint7" class="small" ctrlrange="-2.8973 2.8973"/>
  </actuator>

  <keyframe>
    <key name="ready" qpos="0 -0.78539816 0 -2.35619449 0 1.57079633 0.78539816"
         ctrl="0 -0.78539816 0 -2.35619449 0 1.57079633 0.78539816"/>
  </keyframe>
</mujoco>
