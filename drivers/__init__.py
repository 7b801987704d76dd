"""Drivers for the real robot: Dynamixel Protocol 2.0 servos, MIT-mode CAN actuators, spine grippers,
the BNO055 IMU, and :class:`drivers.hardware.HardwareBackend`, which puts them behind the controller's
backend interface. Of the controller, this package imports only ``controller.backend``."""
