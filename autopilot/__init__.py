"""The flight controller (core, control law, guidance, missions), its offline design tools
(``autopilot.design``), its MAVLink edge (``autopilot.mavlink``), the headless driver
(``autopilot.fly``) and Monte Carlo campaigns (``autopilot.campaign``)."""
