"""The occlusion study: does moving around a cluster recognise what a fixed sensor cannot?

Every labeled recording (simulated, or a user's own: per-point instance labels plus a table of
the instances' classes) is run through the user's chain exactly as ``occlude classify --fuse``
runs it: segment, describe and classify each frame (:func:`occlusion_cli.pipeline.classify_frame`),
track and fuse (:class:`occlusion_cli.track.recording.RecordingTracker`). Ground truth enters
only afterwards, to score:

- :mod:`~occlusion_cli.study.truth`: where a recording's labels, classes and visible
  fractions come from;
- :mod:`~occlusion_cli.study.recording`: one recording scored frame by frame (per object and
  frame its visible fraction, whether it was segmented alone, merged with another object,
  split, or missed, and whether it was named) and track by track (the fused class of each
  object's track as the run goes on);
- :mod:`~occlusion_cli.study.simulate`: simulated runs around a recipe's cluster, and the
  standing-still control (as many frames from the start pose);
- :mod:`~occlusion_cli.study.report`: the table and the figures;
- :mod:`~occlusion_cli.study.whatif`: the same study over other settings of the law.
"""
