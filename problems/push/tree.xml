<?xml version="1.0"?>
<!--
  Push task BTMG (BehaviorTree.CPP format 4): approach above the push start, descend, push
  linearly to the push goal, retreat upwards. Positions in `world`, m.

  Blackboard entries, set by problems/push/task.py for each episode:
    object_start_above / object_start_low: object start (x, y) at the approach / push height
    object_goal_low / object_goal_above: object goal (x, y) at the push / retreat height
    push_start_offset, push_goal_offset: (theta_0, theta_1, 0) and (theta_2, theta_3, 0), the
      learned offsets of the push vector (bound by the ParameterSpace keys
      push_start_offset[0], push_start_offset[1], push_goal_offset[0], push_goal_offset[1])
-->
<root BTCPP_format="4" main_tree_to_execute="Push">
  <BehaviorTree ID="Push">
    <Sequence name="push_skill">
      <MoveTo name="approach" position="{object_start_above}" offset="{push_start_offset}"
              rotation="down" tolerance="0.01" timeout="5.0"/>
      <MoveTo name="descend" position="{object_start_low}" offset="{push_start_offset}"
              rotation="down" tolerance="0.005" timeout="3.0"/>
      <MoveTo name="push" position="{object_goal_low}" offset="{push_goal_offset}"
              rotation="down" tolerance="0.015" timeout="6.0"/>
      <MoveTo name="retreat" position="{object_goal_above}" offset="{push_goal_offset}"
              rotation="down" tolerance="0.01" timeout="3.0"/>
    </Sequence>
  </BehaviorTree>
</root>
