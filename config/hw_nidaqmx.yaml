# hw_bridge_node for the paper's rig: NI PCI-6259 (AO torque reference, AI strain), PCI-6602 (encoder).
hw_bridge_node:
  ros__parameters:
    driver: nidaqmx
    control_period: 0.001
    watchdog_timeout: 0.05
    torque_limit: 10.0
    strain_gauge_gain: 5000.0
    nidaqmx:
      ao_channel: Dev1/ao0
      ai_channel: Dev1/ai0
      counter_channel: Dev2/ctr0
      ai_terminal: differential
      drive_nm_per_volt: 1.0     # set from the drive's analog torque scaling
      drive_offset_volts: 0.0
      ao_limit_volts: 10.0
