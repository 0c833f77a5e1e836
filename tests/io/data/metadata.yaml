# session metadata
asset: "substation-7 / transformer bay"
capture_date: 2026-05-01
camera: FLIR Blackfly S BFS-U3-16S2C
lidar: Ouster OS1-64
operator: j.doe
weather: overcast
