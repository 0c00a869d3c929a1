<?xml version="1.0" encoding="UTF-8"?>
<!--
  Obstacle avoidance BTMG (BehaviorTree.CPP v4, the shape of the paper's bt_obstacle.xml; the
  v3 form it was first written in is tests/fixtures/obstacle_tree_v3.xml).
  Ticked every tree step (20 ms) from the root; the ReactiveFallback re-checks its children
  from the first on every tick, so the highest-priority phase whose condition holds moves:
    goal reached?  |  past threshold 2? -> goal  |  above threshold 1? -> via 2  |  via 1.
  Entries (world frame, m), set by problems/obstacle/task.py from theta and v:
    goal, via_1, via_2           positions; motion_direction  the task frame's x axis;
    threshold_1  height above the goal (task z); threshold_2  distance past the goal's plane
    along the motion direction (task x, negative before the goal); goal_tolerance.
  The moves hold their target (hold="true"), so only the conditions switch phases.
  <TreeNodesModel> (for Groot2) is written by `btmg-oc tree export obstacle`.
-->
<root BTCPP_format="4" main_tree_to_execute="ObstacleAvoidance">
  <BehaviorTree ID="ObstacleAvoidance">
    <ReactiveFallback name="obstacle_root">
      <TcpNear name="goal_reached" point="{goal}" distance="{goal_tolerance}"/>
      <ReactiveSequence name="3-descend">
        <TcpPast name="past_threshold_2" point="{goal}" direction="{motion_direction}" threshold="{threshold_2}"/>
        <MoveTo name="to_goal" position="{goal}" rotation="down" hold="true"/>
      </ReactiveSequence>
      <ReactiveSequence name="2-traverse">
        <TcpAbove name="above_threshold_1" threshold="{threshold_1}" origin="{goal}"/>
        <MoveTo name="to_via_2" position="{via_2}" rotation="down" hold="true"/>
      </ReactiveSequence>
      <MoveTo name="to_via_1" position="{via_1}" rotation="down" hold="true"/>
    </ReactiveFallback>
  </BehaviorTree>
  <TreeNodesModel>
    <Action ID="MoveTo">
      <input_port name="position" type="std::vector&lt;double&gt;">target, world (3 values) [m]</input_port>
      <input_port name="offset" type="std::vector&lt;double&gt;" default="0;0;0">added to position, world (3 values) [m]</input_port>
      <input_port name="rotation" type="btmg::Rotation" default="keep">target orientation: keep, down, or roll;pitch;yaw (rad)</input_port>
      <input_port name="tolerance" type="double" default="0.005">arrival radius [m]</input_port>
      <input_port name="rotation_tolerance" type="double" default="inf">largest orientation error at arrival (angle of R_target R_tcp^T); inf, the default: position only [rad]</input_port>
      <input_port name="timeout" type="double" default="inf">FAILURE when not arrived after this long (tree clock) [s]</input_port>
      <input_port name="hold" type="bool" default="false">stay RUNNING after arrival instead of SUCCESS</input_port>
    </Action>
    <Condition ID="TcpAbove">
      <input_port name="axis" type="btmg::Direction" default="z">direction in world along which the distance is measured</input_port>
      <input_port name="threshold" type="double">signed distance from origin along axis [m]</input_port>
      <input_port name="origin" type="std::vector&lt;double&gt;" default="0;0;0">point in world the distance is measured from (3 values) [m]</input_port>
    </Condition>
    <Condition ID="TcpNear">
      <input_port name="point" type="std::vector&lt;double&gt;">world (3 values) [m]</input_port>
      <input_port name="distance" type="double">radius, &gt;= 0 [m]</input_port>
    </Condition>
    <Condition ID="TcpPast">
      <input_port name="point" type="std::vector&lt;double&gt;">a point of the reference plane, world (3 values) [m]</input_port>
      <input_port name="direction" type="btmg::Direction">the plane's normal, pointing to the side that counts as past</input_port>
      <input_port name="threshold" type="double" default="0">how far past the plane [m]</input_port>
    </Condition>
  </TreeNodesModel>
</root>
