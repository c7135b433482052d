"""ROS plumbing every node shares (topics, QoS, typestore, the node base, ack flow) and the
sources: the sim node, the recorder, the player."""
