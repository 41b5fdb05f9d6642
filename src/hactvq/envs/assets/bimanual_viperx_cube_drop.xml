<!--
  Cube Drop (HACT-Vq paper, "our sim"): the left arm lifts a basket by its handle, the right
  arm drops a cube into it.
  Written for hactvq. It reuses gym-aloha's shipped ALOHA models: scene.xml (table, lights,
  cameras), vx300s_dependencies.xml (meshes) and vx300s_left.xml / vx300s_right.xml (arms). The
  include paths are bare names: hactvq.envs.sim.load_physics compiles this file from a string with
  gym-aloha's assets folder (read in place from the installed package) and this folder supplied
  as MuJoCo's virtual file system (tasks/base.py scene_assets), so nothing from gym-aloha is
  copied into the repository. The actuator block is the joint-position set of
  gym-aloha's bimanual_viperx_transfer_cube.xml, unchanged (16 actuators).
  qpos: [0:8] left arm + fingers, [8:16] right arm + fingers, [16:23] basket free joint,
  [23:30] cube free joint.
-->
<mujoco model="bimanual_viperx_cube_drop">
    <include file="scene.xml"/>
    <include file="vx300s_dependencies.xml"/>
    <worldbody>
        <include file="vx300s_left.xml"/>
        <include file="vx300s_right.xml"/>

        <!-- Open basket: body origin at the centre of its underside; outer 14 x 14 x 6 cm, 8 mm
             walls and floor, so the inside is 12.4 x 12.4 cm and 5.2 cm deep. The handle is a
             4 x 1.2 x 2.5 cm tab standing on the front (-y) wall, left of its middle, thicker than
             the wall; it is grasped from above with the fingers closing along y. -->
        <body name="basket" pos="-0.15 0.5 0">
            <joint name="basket_joint" type="free" frictionloss="0.01"/>
            <!-- 60 g spread over the six geoms as a uniform solid (computed by MuJoCo from them) -->
            <inertial pos="-0.00099 -0.00188 0.02155" mass="0.06"
                      fullinertia="1.735e-4 1.685e-4 2.922e-4 -3.827e-6 3.041e-6 5.734e-6"/>
            <geom name="basket_floor" type="box" size="0.07 0.07 0.004" pos="0 0 0.004"
                  rgba="0.55 0.35 0.15 1" condim="4" solimp="2 1 0.01" solref="0.01 1" friction="1 0.005 0.0001"/>
            <geom name="basket_wall_front" type="box" size="0.07 0.004 0.03" pos="0 -0.066 0.03"
                  rgba="0.55 0.35 0.15 1" condim="4" solimp="2 1 0.01" solref="0.01 1" friction="1 0.005 0.0001"/>
            <geom name="basket_wall_back" type="box" size="0.07 0.004 0.03" pos="0 0.066 0.03"
                  rgba="0.55 0.35 0.15 1" condim="4" solimp="2 1 0.01" solref="0.01 1" friction="1 0.005 0.0001"/>
            <geom name="basket_wall_left" type="box" size="0.004 0.062 0.03" pos="-0.066 0 0.03"
                  rgba="0.55 0.35 0.15 1" condim="4" solimp="2 1 0.01" solref="0.01 1" friction="1 0.005 0.0001"/>
            <geom name="basket_wall_right" type="box" size="0.004 0.062 0.03" pos="0.066 0 0.03"
                  rgba="0.55 0.35 0.15 1" condim="4" solimp="2 1 0.01" solref="0.01 1" friction="1 0.005 0.0001"/>
            <geom name="basket_handle" type="box" size="0.02 0.006 0.0125" pos="-0.035 -0.066 0.0725"
                  rgba="0.35 0.2 0.08 1" condim="4" solimp="2 1 0.01" solref="0.01 1" friction="1.5 0.01 0.0001"/>
        </body>
        <!-- 4 cm cube, 50 g, the contact parameters of gym-aloha's red_box. -->
        <body name="cube" pos="0.15 0.5 0.02">
            <joint name="cube_joint" type="free" frictionloss="0.01"/>
            <inertial pos="0 0 0" mass="0.05" diaginertia="0.002 0.002 0.002"/>
            <geom name="cube" type="box" size="0.02 0.02 0.02" rgba="1 0 0 1"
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
        <key name="start" qpos="0 -0.96 1.16 0 -0.3 0 0.02239 -0.02239  0 -0.96 1.16 0 -0.3 0 0.02239 -0.02239  -0.15 0.5 0 1 0 0 0  0.15 0.5 0.02 1 0 0 0"/>
    </keyframe>
</mujoco>
