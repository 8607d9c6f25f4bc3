"""The lab: live pedals and their wire protocol, the driver's view, the pedal
emulator, the experiment's protocol and the acceptance questionnaire."""
