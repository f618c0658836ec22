"""Replaying rosbag2 bags (``terrain_som replay``): over DDS or into the nodes in process.

:mod:`.selection` which topics play and under which names, :mod:`.in_process` the
deterministic ``--into-graph`` replay, :mod:`.dds` the DDS replay with /clock,
:mod:`.fastdds_xml` its writers' Fast DDS profile, :mod:`.stats` what a replay did.
The command line is :mod:`terrain_som.cli.replay`; the rules are docs/design/replay.md.
"""
