"""Gripper service: five-finger soft hand or two-finger gripper behind one contract."""
