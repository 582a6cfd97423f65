<!--
  wbvla "x2": a humanoid authored by the wbvla project with the joint layout of the AgiBot X2
  prototype described in WholeBodyVLA (arXiv 2512.11047, Sec. 4.1 and App. B.1): two 6-DoF legs
  (hip pitch, roll, yaw; knee; ankle pitch, roll), a 1-DoF waist (yaw), two 7-DoF arms with
  parallel-jaw grippers, an egocentric RGB head camera with RealSense D435i-like intrinsics and
  an IMU. Dimensions, masses and inertias are plausible approximations (about 35 kg, about 1.3 m):
  this is NOT the vendor's model. Primitive geoms only, so that it simulates and renders fast on a CPU.

  Frames: x forward, y left, z up. Flexion signs: hip pitch < 0 swings the thigh forward, knee > 0
  bends the knee, ankle pitch < 0 lifts the toes, elbow > 0 bends the elbow.
  Actuators are not declared here: wbvla adds PD position actuators from the robot spec
  (gains and torque limits live in one place, robots/x2.py).
-->
<mujoco model="wbvla_x2">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" iterations="20" ls_iterations="10"/>

  <default>
    <default class="x2">
      <joint damping="0.3" armature="0.02"/>
      <geom contype="2" conaffinity="1" condim="3" friction="0.8 0.02 0.01" material="shell"/>
      <site group="5" rgba="1 0 0 1" size="0.01"/>
      <default class="foot">
        <geom type="box" size="0.11 0.05 0.015" friction="1.0 0.02 0.01" material="sole"/>
      </default>
      <default class="arm">
        <joint armature="0.01" damping="0.2"/>
      </default>
      <default class="finger">
        <joint type="slide" axis="0 1 0" range="0 0.04" armature="0.001" damping="1"/>
        <geom type="box" size="0.012 0.006 0.035" material="dark" friction="1.5 0.02 0.01"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="shell" rgba="0.85 0.86 0.88 1"/>
    <material name="dark" rgba="0.18 0.19 0.22 1"/>
    <material name="sole" rgba="0.12 0.12 0.12 1"/>
    <material name="accent" rgba="0.15 0.45 0.85 1"/>
  </asset>

  <worldbody>
    <body name="pelvis" pos="0 0 0.75" childclass="x2">
      <freejoint name="floating_base"/>
      <inertial pos="0 0 0" mass="4.0" diaginertia="0.030 0.020 0.035"/>
      <geom type="box" size="0.07 0.11 0.05" material="dark"/>
      <site name="imu" pos="0 0 0"/>

      <!-- left leg -->
      <body name="left_hip_pitch_link" pos="0 0.09 -0.06">
        <inertial pos="0 0 0" mass="1.0" diaginertia="0.0015 0.0015 0.0015"/>
        <joint name="left_hip_pitch" axis="0 1 0" range="-2.4 1.6"/>
        <body name="left_hip_roll_link" pos="0 0 0">
          <inertial pos="0 0 -0.02" mass="1.0" diaginertia="0.0015 0.0015 0.0015"/>
          <joint name="left_hip_roll" axis="1 0 0" range="-0.4 1.2"/>
          <geom type="sphere" size="0.05" material="dark"/>
          <body name="left_hip_yaw_link" pos="0 0 -0.04">
            <joint name="left_hip_yaw" axis="0 0 1" range="-1.0 1.0"/>
            <inertial pos="0 0 -0.13" mass="3.0" diaginertia="0.024 0.024 0.004"/>
            <geom type="capsule" fromto="0 0 -0.02 0 0 -0.24" size="0.05"/>
            <body name="left_knee_link" pos="0 0 -0.30">
              <joint name="left_knee" axis="0 1 0" range="-0.05 2.4"/>
              <inertial pos="0 0 -0.12" mass="2.0" diaginertia="0.016 0.016 0.002"/>
              <geom type="capsule" fromto="0 0 -0.02 0 0 -0.25" size="0.04"/>
              <body name="left_ankle_pitch_link" pos="0 0 -0.30">
                <joint name="left_ankle_pitch" axis="0 1 0" range="-0.9 0.9"/>
                <inertial pos="0 0 0" mass="0.3" diaginertia="0.0003 0.0003 0.0003"/>
                <body name="left_foot" pos="0 0 0">
                  <joint name="left_ankle_roll" axis="1 0 0" range="-0.4 0.4"/>
                  <inertial pos="0.03 0 -0.045" mass="0.6" diaginertia="0.0006 0.0025 0.0028"/>
                  <geom name="left_foot_sole" class="foot" pos="0.03 0 -0.045"/>
                  <site name="left_sole" pos="0.03 0 -0.06"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- right leg (mirror of the left) -->
      <body name="right_hip_pitch_link" pos="0 -0.09 -0.06">
        <inertial pos="0 0 0" mass="1.0" diaginertia="0.0015 0.0015 0.0015"/>
        <joint name="right_hip_pitch" axis="0 1 0" range="-2.4 1.6"/>
        <body name="right_hip_roll_link" pos="0 0 0">
          <inertial pos="0 0 -0.02" mass="1.0" diaginertia="0.0015 0.0015 0.0015"/>
          <joint name="right_hip_roll" axis="1 0 0" range="-1.2 0.4"/>
          <geom type="sphere" size="0.05" material="dark"/>
          <body name="right_hip_yaw_link" pos="0 0 -0.04">
            <joint name="right_hip_yaw" axis="0 0 1" range="-1.0 1.0"/>
            <inertial pos="0 0 -0.13" mass="3.0" diaginertia="0.024 0.024 0.004"/>
            <geom type="capsule" fromto="0 0 -0.02 0 0 -0.24" size="0.05"/>
            <body name="right_knee_link" pos="0 0 -0.30">
              <joint name="right_knee" axis="0 1 0" range="-0.05 2.4"/>
              <inertial pos="0 0 -0.12" mass="2.0" diaginertia="0.016 0.016 0.002"/>
              <geom type="capsule" fromto="0 0 -0.02 0 0 -0.25" size="0.04"/>
              <body name="right_ankle_pitch_link" pos="0 0 -0.30">
                <joint name="right_ankle_pitch" axis="0 1 0" range="-0.9 0.9"/>
                <inertial pos="0 0 0" mass="0.3" diaginertia="0.0003 0.0003 0.0003"/>
                <body name="right_foot" pos="0 0 0">
                  <joint name="right_ankle_roll" axis="1 0 0" range="-0.4 0.4"/>
                  <inertial pos="0.03 0 -0.045" mass="0.6" diaginertia="0.0006 0.0025 0.0028"/>
                  <geom name="right_foot_sole" class="foot" pos="0.03 0 -0.045"/>
                  <site name="right_sole" pos="0.03 0 -0.06"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- waist and upper body -->
      <body name="torso" pos="0 0 0.06">
        <joint name="waist_yaw" axis="0 0 1" range="-1.2 1.2" armature="0.03"/>
        <inertial pos="0 0 0.20" mass="7.0" diaginertia="0.12 0.09 0.06"/>
        <geom type="box" pos="0 0 0.20" size="0.08 0.13 0.16"/>
        <geom type="box" pos="0.081 0 0.24" size="0.002 0.06 0.05" material="accent" contype="0" conaffinity="0"/>
        <body name="head" pos="0 0 0.44">
          <inertial pos="0 0 0" mass="1.5" diaginertia="0.006 0.006 0.005"/>
          <geom type="capsule" fromto="0 0 -0.06 0 0 -0.02" size="0.035" material="dark"/>
          <geom type="box" size="0.07 0.08 0.08"/>
          <geom type="box" pos="0.071 0 0.01" size="0.002 0.06 0.025" material="dark" contype="0" conaffinity="0"/>
          <!-- D435i-like RGB: 640x480 with fx = fy = 615 px gives a vertical fov of 42.6 degrees;
               mounted at the front of the head, pitched 35 degrees down toward the workspace. -->
          <camera name="head_camera" pos="0.075 0 0.01" xyaxes="0 -1 0 0.5736 0 0.8192" fovy="42.6"/>
        </body>

        <!-- left arm -->
        <body name="left_shoulder_pitch_link" pos="0 0.17 0.32" childclass="arm">
          <joint name="left_shoulder_pitch" axis="0 1 0" range="-3.0 1.0"/>
          <inertial pos="0 0.02 0" mass="0.5" diaginertia="0.0005 0.0005 0.0005"/>
          <geom type="sphere" size="0.045" material="dark"/>
          <body name="left_shoulder_roll_link" pos="0 0.04 0">
            <joint name="left_shoulder_roll" axis="1 0 0" range="-0.3 2.4"/>
            <inertial pos="0 0 -0.02" mass="0.5" diaginertia="0.0005 0.0005 0.0005"/>
            <body name="left_upper_arm" pos="0 0 -0.03">
              <joint name="left_shoulder_yaw" axis="0 0 1" range="-2.0 2.0"/>
              <inertial pos="0 0 -0.10" mass="1.0" diaginertia="0.0040 0.0040 0.0008"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.19" size="0.035"/>
              <body name="left_forearm" pos="0 0 -0.22">
                <joint name="left_elbow" axis="0 -1 0" range="-0.1 2.4"/>
                <inertial pos="0 0 -0.10" mass="0.7" diaginertia="0.0025 0.0025 0.0005"/>
                <geom type="capsule" fromto="0 0 -0.02 0 0 -0.19" size="0.03"/>
                <body name="left_wrist_yaw_link" pos="0 0 -0.21">
                  <joint name="left_wrist_yaw" axis="0 0 1" range="-2.0 2.0"/>
                  <inertial pos="0 0 0" mass="0.2" diaginertia="0.0002 0.0002 0.0002"/>
                  <body name="left_wrist_pitch_link" pos="0 0 -0.02">
                    <joint name="left_wrist_pitch" axis="0 1 0" range="-1.2 1.2"/>
                    <inertial pos="0 0 0" mass="0.2" diaginertia="0.0002 0.0002 0.0002"/>
                    <body name="left_hand" pos="0 0 -0.02">
                      <joint name="left_wrist_roll" axis="1 0 0" range="-1.2 1.2"/>
                      <inertial pos="0 0 -0.04" mass="0.4" diaginertia="0.0006 0.0006 0.0004"/>
                      <geom type="box" pos="0 0 -0.03" size="0.03 0.05 0.03" material="dark"/>
                      <site name="left_grasp" pos="0 0 -0.10"/>
                      <body name="left_finger_a" pos="0 0.005 -0.09">
                        <joint name="left_gripper" class="finger" axis="0 1 0"/>
                        <inertial pos="0 0 0" mass="0.05" diaginertia="0.00002 0.00002 0.00002"/>
                        <geom class="finger"/>
                      </body>
                      <body name="left_finger_b" pos="0 -0.005 -0.09">
                        <joint name="left_gripper_mirror" class="finger" axis="0 -1 0"/>
                        <inertial pos="0 0 0" mass="0.05" diaginertia="0.00002 0.00002 0.00002"/>
                        <geom class="finger"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>

        <!-- right arm (mirror of the left) -->
        <body name="right_shoulder_pitch_link" pos="0 -0.17 0.32" childclass="arm">
          <joint name="right_shoulder_pitch" axis="0 1 0" range="-3.0 1.0"/>
          <inertial pos="0 -0.02 0" mass="0.5" diaginertia="0.0005 0.0005 0.0005"/>
          <geom type="sphere" size="0.045" material="dark"/>
          <body name="right_shoulder_roll_link" pos="0 -0.04 0">
            <joint name="right_shoulder_roll" axis="1 0 0" range="-2.4 0.3"/>
            <inertial pos="0 0 -0.02" mass="0.5" diaginertia="0.0005 0.0005 0.0005"/>
            <body name="right_upper_arm" pos="0 0 -0.03">
              <joint name="right_shoulder_yaw" axis="0 0 1" range="-2.0 2.0"/>
              <inertial pos="0 0 -0.10" mass="1.0" diaginertia="0.0040 0.0040 0.0008"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.19" size="0.035"/>
              <body name="right_forearm" pos="0 0 -0.22">
                <joint name="right_elbow" axis="0 -1 0" range="-0.1 2.4"/>
                <inertial pos="0 0 -0.10" mass="0.7" diaginertia="0.0025 0.0025 0.0005"/>
                <geom type="capsule" fromto="0 0 -0.02 0 0 -0.19" size="0.03"/>
                <body name="right_wrist_yaw_link" pos="0 0 -0.21">
                  <joint name="right_wrist_yaw" axis="0 0 1" range="-2.0 2.0"/>
                  <inertial pos="0 0 0" mass="0.2" diaginertia="0.0002 0.0002 0.0002"/>
                  <body name="right_wrist_pitch_link" pos="0 0 -0.02">
                    <joint name="right_wrist_pitch" axis="0 1 0" range="-1.2 1.2"/>
                    <inertial pos="0 0 0" mass="0.2" diaginertia="0.0002 0.0002 0.0002"/>
                    <body name="right_hand" pos="0 0 -0.02">
                      <joint name="right_wrist_roll" axis="1 0 0" range="-1.2 1.2"/>
                      <inertial pos="0 0 -0.04" mass="0.4" diaginertia="0.0006 0.0006 0.0004"/>
                      <geom type="box" pos="0 0 -0.03" size="0.03 0.05 0.03" material="dark"/>
                      <site name="right_grasp" pos="0 0 -0.10"/>
                      <body name="right_finger_a" pos="0 -0.005 -0.09">
                        <joint name="right_gripper" class="finger" axis="0 -1 0"/>
                        <inertial pos="0 0 0" mass="0.05" diaginertia="0.00002 0.00002 0.00002"/>
                        <geom class="finger"/>
                      </body>
                      <body name="right_finger_b" pos="0 0.005 -0.09">
                        <joint name="right_gripper_mirror" class="finger" axis="0 1 0"/>
                        <inertial pos="0 0 0" mass="0.05" diaginertia="0.00002 0.00002 0.00002"/>
                        <geom class="finger"/>
                      </body>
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

  <equality>
    <!-- each gripper is one actuated DoF: the second finger mirrors the first -->
    <joint joint1="left_gripper_mirror" joint2="left_gripper" polycoef="0 1 0 0 0" solref="0.005 1"/>
    <joint joint1="right_gripper_mirror" joint2="right_gripper" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>
</mujoco>
