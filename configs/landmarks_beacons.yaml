# Two-band beacons (RoboCup legged-league style): a cylinder with two coloured bands stacked,
# one of them pink; the id is read top to bottom (e.g. MB = pink over sky blue). Calibrated
# on real robot images of a field lit from behind by windows, where the bands are dark: the
# value minima are low and the pink band reads as a red hue. See configs/README.md.
name: two-band-beacons
colour_space: hsv
classes:
  M: {name: pink,     bgr: [120, 60, 210], hue_deg: [325, 22],  sat_min: 90,  val_min: 30}
  Y: {name: yellow,   bgr: [40, 200, 220], hue_deg: [45, 70],   sat_min: 120, val_min: 60}
  B: {name: sky blue, bgr: [200, 150, 40], hue_deg: [152, 230], sat_min: 90,  val_min: 18}
  G: {name: green,    bgr: [60, 120, 20],  hue_deg: [95, 145],  sat_min: 170, val_min: 10}
layout:
  primitives: 2
  arrangement: stacked
  width_m: 0.10   # cylinder diameter (the visible width of the band)
  height_m: 0.10  # one band
  gap_m: 0.0
ids: [MB, BM, MY, YM, MG, GM]
