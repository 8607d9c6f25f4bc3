"""The lab: live pedals, their wire protocol and calibration, the live set-up, the driver's
view, the pedal emulator, the experiment's protocol and the acceptance questionnaire."""
