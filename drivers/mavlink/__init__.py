"""MAVLink: the IMU link over pymavlink and the NED/FRD <-> model frame conversions."""
