<!--
  Cube Stack (HACT-Vq paper, "our sim"): the right arm places the red cube at the table centre,
  the left arm stacks the green cube on it.
  Written for hactvq. It reuses gym-aloha's shipped ALOHA models: scene.xml (table, lights,
  cameras), vx300s_dependencies.xml (meshes) and vx300s_left.xml / vx300s_right.xml (arms). The
  include paths are bare names: hactvq.envs.sim.load_physics compiles this file from a string with
  gym-aloha's assets folder (read in place from the installed package) and this folder supplied
  as MuJoCo's virtual file system (tasks/base.py scene_assets), so nothing from gym-aloha is
  copied into the repository. The actuator block is the joint-position set of
  gym-aloha's bimanual_viperx_transfer_cube.xml, unchanged (16 actuators).
  qpos: [0:8] left arm + fingers, [8:16] right arm + fingers, [16:23] red_box free joint,
  [23:30] green_box free joint.
-->
<mujoco model="bimanual_viperx_cube_stack">
    <include file="scene.xml"/>
    <include file="vx300s_dependencies.xml"/>
    <worldbody>
        <include file="vx300s_left.xml"/>
        <include file="vx300s_right.xml"/>

        <!-- 4 cm cubes, 50 g, the contact parameters of gym-aloha's red_box. -->
        <body name="red_box" pos="0.15 0.5 0.02">
            <joint name="red_box_joint" type="free" frictionloss="0.01"/>
            <inertial pos="0 0 0" mass="0.05" diaginertia="0.002 0.002 0.002"/>
            <geom name="red_box" type="box" size="0.02 0.02 0.02" rgba="1 0 0 1"
                  condim="4" solimp="2 1 0.01" solref="0.01 1" friction="1 0.005 0.0001"/>
        </body>
        <body name="green_box" pos="-0.15 0.5 0.02">
            <joint name="green_box_joint" type="free" frictionloss="0.01"/>
            <inertial pos="0 0 0" mass="0.05" diaginertia="0.002 0.002 0.002"/>
            <geom name="green_box" type="box" size="0.02 0.02 0.02" rgba="0 1 0 1"
                  condim="4" solimp="2 1 0.01" solref="0.01 1" friction="1 0.005 0.0001"/>
        </body>
    </worldbody>

    <actuator>
        <position ctrllimited="true" ctrlrange="-3.14158 3.14158" joint="vx300s_left/waist" kp="800"  user="1" forcelimited="true" forcerange="-150 150"/>
        <position ctrllimited="true" ctrlrange="-1.85005 1.25664" joint="vx300s_left/shoulder" kp="1600"  user="1" forcelimited="true" forcerange="-300 300"/>
        <position ctrllimited="true" ctrlrange="-1.76278 1.6057" joint="vx300s_left/elbow" kp="800"  user="1" forcelimited="true" forcerange="-100 100"/>
        <position ctrllimited="true" ctrlrange="-3.14158 3.14158" joint="vx300s_left/forearm_roll" kp="10"  user="1" forcelimited="true" forcerange="-100 100"/>
        <position ctrllimited="true" ctrlrange="-1.8675 2.23402" joint="vx300s_left/wrist_angle" kp="50"  user="1"/>
        <position ctrllimited="true" ctrlrange="-3.14158 3.14158" joint="vx300s_left/wrist_rotate" kp="20"  user="1"/>
        <position ctrllimited="true" ctrlrange="0.021 0.057" joint="vx300s_left/left_finger" kp="200"  user="1"/>
        <position ctrllimited="true" ctrlrange="-0.057 -0.021" joint="vx300s_left/right_finger" kp="200"  user="1"/>

        <position ctrllimited="true" ctrlrange="-3.14158 3.14158" joint="vx300s_right/waist" kp="800"  user="1" forcelimited="true" forcerange="-150 150"/>
        <position ctrllimited="true" ctrlrange="-1.85005 1.25664" joint="vx300s_right/shoulder" kp="1600"  user="1" forcelimited="true" forcerange="-300 300"/>
        <position ctrllimited="true" ctrlrange="-1.76278 1.6057" joint="vx300s_right/elbow" kp="800"  user="1" forcelimited="true" forcerange="-100 100"/>
        <position ctrllimited="true" ctrlrange="-3.14158 3.14158" joint="vx300s_right/forearm_roll" kp="10"  user="1" forcelimited="true" forcerange="-100 100"/>
        <position ctrllimited="true" ctrlrange="-1.8675 2.23402" joint="vx300s_right/wrist_angle" kp="50"  user="1"/>
        <position ctrllimited="true" ctrlrange="-3.14158 3.14158" joint="vx300s_right/wrist_rotate" kp="20"  user="1"/>
        <position ctrllimited="true" ctrlrange="0.021 0.057" joint="vx300s_right/left_finger" kp="200"  user="1"/>
        <position ctrllimited="true" ctrlrange="-0.057 -0.021" joint="vx300s_right/right_finger" kp="200"  user="1"/>

    </actuator>

    <keyframe>
        <key name="start" qpos="0 -0.96 1.16 0 -0.3 0 0.02239 -0.02239  0 -0.96 1.16 0 -0.3 0 0.02239 -0.02239  0.15 0.5 0.02 1 0 0 0  -0.15 0.5 0.02 1 0 0 0"/>
    </keyframe>
</mujoco>
