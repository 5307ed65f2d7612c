"""The ROS 2 layer: the only part of riemannian_planner that imports rclpy or message types
(test/test_layers.py enforces it). The node (:mod:`.node`) with its scheduler
(:mod:`.scheduler`, pure Python), its parameters (:mod:`.parameters`), the conversions between
messages and the solver core (:mod:`.conversions`), the MCAP plan log (:mod:`.recording`),
replay (:mod:`.replay`), a command-line client (:mod:`.client`) and fault injection for the
reliability tests (:mod:`.faults`)."""
