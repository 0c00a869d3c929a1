<!--
  Obstacle avoidance BTMG (BehaviorTree.CPP v3, the shape of the paper's bt_obstacle.xml).
  Ticked every tree step (20 ms) from the root; the ReactiveFallback re-checks its children
  from the first on every tick, so the highest-priority phase whose condition holds moves:
    goal reached?  |  past threshold 2? -> goal  |  above threshold 1? -> via 2  |  via 1.
  Entries (world frame, m), set by problems/obstacle/task.py from theta and v:
    goal, via_1, via_2           positions; motion_direction  the task frame's x axis;
    threshold_1  height above the goal (task z); threshold_2  distance past the goal's plane
    along the motion direction (task x, negative before the goal); goal_tolerance.
  The moves hold their target (hold="true"), so only the conditions switch phases.
-->
<root main_tree_to_execute="ObstacleAvoidance">
    <BehaviorTree ID="ObstacleAvoidance">
        <ReactiveFallback name="obstacle_root">
            <TcpNear name="goal_reached" point="{goal}" distance="{goal_tolerance}"/>
            <ReactiveSequence name="3-descend">
                <TcpPast name="past_threshold_2"
                        point="{goal}"
                        direction="{motion_direction}"
                        threshold="{threshold_2}"/>
                <MoveTo name="to_goal" position="{goal}" rotation="down" hold="true"/>
            </ReactiveSequence>
            <ReactiveSequence name="2-traverse">
                <TcpAbove name="above_threshold_1"
                        axis="z"
                        origin="{goal}"
                        threshold="{threshold_1}"/>
                <MoveTo name="to_via_2" position="{via_2}" rotation="down" hold="true"/>
            </ReactiveSequence>
            <MoveTo name="to_via_1" position="{via_1}" rotation="down" hold="true"/>
        </ReactiveFallback>
    </BehaviorTree>
</root>
