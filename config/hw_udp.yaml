# hw_bridge_node for a microcontroller rig speaking the flexlink UDP protocol.
hw_bridge_node:
  ros__parameters:
    driver: udp
    control_period: 0.001
    watchdog_timeout: 0.05
    torque_limit: 10.0
    torque_rate_limit: 1000.0
    position_min: -0.4363
    position_max: 0.4363
    udp:
      device_host: 127.0.0.1   # the device's address; only its packets are accepted
      device_port: 47000
      local_host: 127.0.0.1
      local_port: 0
      key_file: ""             # required: path of the rig's key file (mode 0600), see docs/hardware.md
      timeout: 0.1
