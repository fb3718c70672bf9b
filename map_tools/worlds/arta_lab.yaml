# The ARTA lab of the study (paper Fig. 5): a clear floor of about 9 m x 6 m, two obstacles the
# chair weaves between, the experimenter's desk in a corner, and the two tracks. The start spot
# (marked on the floor in the study) lies on both tracks: the bottom of the figure-8's left lobe,
# which is also the middle of the rectangle's lower edge's left half, facing +x.
# Frame: origin at the room's inner lower-left corner; metres, radians, RGB 0..255.
name: arta_lab
room:
  size: [9.0, 6.0]
  wall_thickness: 0.15
  wall_height: 2.4
  wall_colour: [205, 200, 190]
  floor_colour: [165, 160, 150]
obstacles:
  - name: crate
    type: box
    center: [3.0, 3.0]
    size: [0.6, 0.6]
    yaw: 0.3
    height: 0.9
    colour: [230, 126, 34]
  - name: barrel
    type: cylinder
    center: [6.0, 3.0]
    radius: 0.3
    height: 1.0
    colour: [41, 128, 185]
desk:
  name: desk
  center: [7.6, 5.55]
  size: [1.6, 0.8]
  yaw: 0.0
  height: 0.75
  colour: [139, 94, 60]
start: [3.0, 1.8, 0.0]
tracks:
  # Lobes of radius 1.2 m round each obstacle, crossing midway between them.
  figure8:
    type: figure8
    around: [crate, barrel]
    lobe_radius: 1.2
  # The figure-8's bounding box with rounded corners: touches it at the start spot.
  rectangle:
    type: rectangle
    center: [4.5, 3.0]
    size: [5.4, 2.4]
    corner_radius: 0.8
