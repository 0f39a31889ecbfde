"""XCP on CAN for the controller node: the slave, its memory image and the A2L writer."""
