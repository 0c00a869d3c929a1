<!--
  Obstacle avoidance with an optimal-control motion generator (BehaviorTree.CPP v3).
  Ticked every tree step (20 ms) from the root: once the TCP is within goal_tolerance of the
  goal the tree succeeds; until then PlanMoveTo plans one motion from the start to the goal
  (IPOPT, on its first tick) and follows it.
  Entries (world frame, SI), set by problems/obstacle-ocp/task.py from theta and v:
    goal (m); obstacles  the obstacle box as the robot knows it (nominal v): centre, size
    (m), roll;pitch;yaw (rad); clearance, height_bias (m), time_weight (1/s): theta;
    goal_tolerance (m); max_solve_time (s).
-->
<root main_tree_to_execute="ObstacleAvoidanceOcp">
    <BehaviorTree ID="ObstacleAvoidanceOcp">
        <ReactiveFallback name="obstacle_ocp_root">
            <TcpNear name="goal_reached" point="{goal}" distance="{goal_tolerance}"/>
            <PlanMoveTo name="plan_to_goal"
                        goal="{goal}"
                        obstacles="{obstacles}"
                        clearance="{clearance}"
                        height_bias="{height_bias}"
                        time_weight="{time_weight}"
                        max_solve_time="{max_solve_time}"
                        tolerance="{goal_tolerance}"/>
        </ReactiveFallback>
    </BehaviorTree>
</root>
