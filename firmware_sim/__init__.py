"""Virtual hardware: motor driver, clutch driver and encoders on CAN, stepping hil.model."""
