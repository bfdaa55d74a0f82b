"""Tracking segments across frames and fusing their class beliefs into objects.

- :mod:`~occlusion_cli.track.observe`: one frame's segments moved to the world frame with the
  frame's pose (:class:`Observation`), with what the frame itself says about each view: how
  complete it is (the share of its outline not hidden by something nearer or cut by the image
  border) and which pairs of segments have a nearer segment between them (one object split by
  an occluder, the paper's Fig. 10 situation, rather than two objects).
- :mod:`~occlusion_cli.track.tracker`: the association of observations with object tracks
  (gating on position and footprint overlap; a segment covering two tracks, a track split into
  two segments; tracks started, resumed after an occlusion, ended).
- :mod:`~occlusion_cli.track.fusion`: the fusion rules (weighted sum of log-probabilities,
  weighted majority vote) and the per-object summary (fused class, confidence, views, angle
  swept around it).
- :mod:`~occlusion_cli.track.recording`: the one entry point that classified frames go
  through (the demo, ``occlude classify --fuse``, ``occlude batch`` and the occlusion study).

Nothing here reads ground truth: the study (:mod:`occlusion_cli.study`) scores the tracks
against it afterwards.
"""
