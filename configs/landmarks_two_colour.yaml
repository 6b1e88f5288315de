# Two-colour beacons: two bands stacked, yellow over blue (YB) or blue over yellow (BY), and
# nothing else. Two codes for a whole site, so many landmarks show the same one: the codes are
# classes, not identities (unique_ids: false), and the detector reports each sighting as one of
# its class that it cannot tell from the others (see configs/README.md). The colours and their
# HSV boxes are the default palette's yellow and blue (landmarks.yaml), 180 degrees apart in hue.
name: two-colour-beacons
colour_space: hsv
unique_ids: false
classes:
  Y: {name: yellow, bgr: [40, 200, 220], hue_deg: [40, 75],   sat_min: 90, val_min: 50}
  B: {name: blue,   bgr: [200, 60, 40],  hue_deg: [215, 255], sat_min: 90, val_min: 50}
layout:
  primitives: 2
  arrangement: stacked  # read top to bottom
  width_m: 0.10
  height_m: 0.10        # one band
  gap_m: 0.0
ids: [YB, BY]
robots:
  aibo:
    layout: {mount_height_m: 0.10}
  sdr4x:
    layout: {mount_height_m: 0.30}
