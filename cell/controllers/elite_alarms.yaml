# Alarm codes of an Elite EC controller as scancell knows them: the code the controller reports
# (getAlarmNum) and the text scancell publishes with it in robot/status. The simulated controller
# (`scancell sim robot --vendor-protocol`) raises exactly these; for a real controller, add the codes
# of its alarm list (Elite's manual) here: an unknown code is still published, with its number and
# the controller's state.
alarms:
  1001: "emergency stop pressed"
  1002: "collision detected: protective stop"
  1003: "servo power off during motion"
  1004: "transparent transmission: buffer ran empty while moving"
  1005: "joint velocity over the controller's limit"
  1006: "joint acceleration over the controller's limit"
  1007: "joint position outside its range"
  1008: "command connection lost during transparent transmission"
  1009: "protective stop: a safeguard input opened"
