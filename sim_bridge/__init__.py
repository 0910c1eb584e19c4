"""The MuJoCo virtual plant and the emulated devices (CAN drive nodes, MAVLink IMU)."""
