"""MuJoCo Go1 joystick environment (Playground Go1JoystickFlatTerrain on the CPU), evaluation protocol and the sim node."""
