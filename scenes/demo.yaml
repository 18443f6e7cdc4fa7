# Small and fast: few objects, one view, a 320x240 crop of the NOCS-REAL camera's scale.
name: demo
objects: [1, 3]
views: 1
distance: [0.5, 0.9]
intrinsics: "295.5,295.1,160.3,121.1,320,240"
sensor: structured_light
