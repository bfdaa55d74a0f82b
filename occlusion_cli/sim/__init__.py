"""The simulated RGB-D robot: procedural objects, scenes on a floor, an Asus Xtion model that
ray casts true occlusion, simulated circling runs and isolated training views.

Everything is seeded: the same recipe and seed give the same bytes.
"""
