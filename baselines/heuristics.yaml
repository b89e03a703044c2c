# PHOSA-style heuristics for the 20 BEHAVE object categories (read by baselines/phosa/heuristics.py).
#
# Templates are read in their canonical frame: metres, y up, the object's front towards +z (the procedural
# templates of chore-synth and BEHAVE's scans). Object parts are vertex sets derived from geometry only,
# so the rules also work on a real scan:
#   x / y / z: [lo, hi]   a band of the template's bounding box along that axis, normalised to 0..1
#                          (y: 0 = bottom, 1 = top; x: 0 = left (-x), 1 = right; z: 0 = back, 1 = front)
#   facing: up | down | left | right | back | front   vertex normal within 45 degrees of that direction
#   all: true              every vertex
# Keys of one selector must all hold (AND); a part given as a list of selectors is their union (OR).
#
# interactions: alternative contact sets (the one with the lowest part-interaction loss after the object
# initialisation is used, PHOSA's hand-made pairs generalised to "sit on it or carry it"). A pair
# [object_part, [body parts]] pulls the nearest points of that object part and of those body parts
# together. Body parts are the 14 CHORE parts (docs/body-models.md#the-14-chore-body-parts): head, left_foot, left_forearm (hand
# and wrist), left_leg, left_midarm, left_upperarm, right_foot, right_forearm, right_leg, right_midarm,
# right_upperarm, torso, upper_left_leg, upper_right_leg.
#
# scale: mean intrinsic scale of the object relative to its template (1.0: the templates are metric);
# scale_weight: weight of the prior (scale - mean)^2; depth_threshold (metres): person and object interact
# when their depth ranges come within this distance; box_expansion: the 2D boxes are grown by this fraction
# of their size before testing for overlap.
#
# To add a category: add a block under `categories` named like the object folder and put its template at
# objects/<name>/<name>_f1000.ply in the BEHAVE root.

defaults:
  scale: 1.0
  scale_weight: 100.0
  depth_threshold: 0.5
  box_expansion: 0.1

categories:
  backpack:
    parts:
      back: {z: [0.0, 0.2]}
      handle: {y: [0.9, 1.0]}
    interactions:
      worn: [[back, [torso, left_upperarm, right_upperarm]]]
      carried: [[handle, [left_forearm, right_forearm]]]
    box_expansion: 0.2

  basketball:
    parts:
      ball: {all: true}
    interactions:
      held: [[ball, [left_forearm]], [ball, [right_forearm]]]
    box_expansion: 0.3

  boxlarge: &box
    parts:
      sides: [{x: [0.0, 0.08]}, {x: [0.92, 1.0]}]
      bottom: {y: [0.0, 0.08]}
    interactions:
      sides: [[sides, [left_forearm]], [sides, [right_forearm]]]
      under: [[bottom, [left_forearm]], [bottom, [right_forearm]]]

  boxlong: *box
  boxmedium: *box
  boxsmall:
    <<: *box
    box_expansion: 0.2
  boxtiny:
    <<: *box
    box_expansion: 0.3

  chairblack: &chair
    parts:
      seat: {y: [0.3, 0.6], facing: up}
      back: {y: [0.6, 1.0], z: [0.0, 0.35]}
    interactions:
      sit: [[seat, [upper_left_leg, torso]], [seat, [upper_right_leg, torso]]]
      lift: [[back, [left_forearm, right_forearm]]]

  chairwood: *chair

  keyboard:
    parts:
      sides: [{x: [0.0, 0.1]}, {x: [0.9, 1.0]}]
    interactions:
      carried: [[sides, [left_forearm]], [sides, [right_forearm]]]
    box_expansion: 0.3

  monitor:
    parts:
      sides: [{x: [0.0, 0.1], y: [0.3, 1.0]}, {x: [0.9, 1.0], y: [0.3, 1.0]}]
    interactions:
      carried: [[sides, [left_forearm]], [sides, [right_forearm]]]
    box_expansion: 0.2

  plasticcontainer:
    parts:
      sides: [{x: [0.0, 0.08]}, {x: [0.92, 1.0]}]
    interactions:
      lifted: [[sides, [left_forearm]], [sides, [right_forearm]]]

  stool:
    parts:
      seat: {y: [0.85, 1.0], facing: up}
      rim: {y: [0.85, 1.0]}
    interactions:
      sit: [[seat, [upper_left_leg, torso]], [seat, [upper_right_leg, torso]]]
      carried: [[rim, [left_forearm, right_forearm]]]

  suitcase:
    parts:
      handle: {y: [0.9, 1.0]}
    interactions:
      hung: [[handle, [left_forearm, right_forearm]]]

  tablesmall: &table
    parts:
      top: {y: [0.9, 1.0]}
    interactions:
      moved: [[top, [left_forearm]], [top, [right_forearm]]]

  tablesquare: *table

  toolbox:
    parts:
      handle: {y: [0.8, 1.0]}
    interactions:
      hung: [[handle, [left_forearm, right_forearm]]]
    box_expansion: 0.2

  trashbin:
    parts:
      rim: {y: [0.85, 1.0]}
      sides: [{x: [0.0, 0.1]}, {x: [0.9, 1.0]}]
    interactions:
      rim: [[rim, [left_forearm]], [rim, [right_forearm]]]
      sides: [[sides, [left_forearm]], [sides, [right_forearm]]]
    box_expansion: 0.2

  yogaball:
    parts:
      top: {y: [0.75, 1.0]}
      ball: {all: true}
    interactions:
      sit: [[top, [upper_left_leg, upper_right_leg, torso]]]
      played: [[ball, [left_forearm]], [ball, [right_forearm]]]

  yogamat:
    parts:
      top: {facing: up}
    interactions:
      stand: [[top, [left_foot]], [top, [right_foot]]]
      lie: [[top, [torso]], [top, [head]]]
    depth_threshold: 1.0
