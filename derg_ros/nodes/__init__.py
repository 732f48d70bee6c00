"""ROS 2 nodes (thin wrappers over the core); the graph arrives with the ROS issue."""
