# ARS disabled (Table 6, ID 0): every query takes the DDIM update.
enabled: false
detection: 0.0
map: 0.0
motion: 0.0
planning: 0.0
