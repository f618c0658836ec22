"""The Fast DDS profile of a DDS replay: its writers heartbeat every 1 ms, not 3 s.

Fast DDS repairs and acknowledges on the writer heartbeat; a short one makes the
replay's waits for acknowledgements take milliseconds.  docs/design/replay.md.
"""

from __future__ import annotations

import os
import tempfile

FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com"><profiles>
  <data_writer profile_name="terrain_som_replay_writer" is_default_profile="true">
    <times><heartbeatPeriod><sec>0</sec><nanosec>1000000</nanosec></heartbeatPeriod></times>
  </data_writer>
</profiles></dds>
"""


def fast_acknowledgements() -> None:
    """Give this process's Fast DDS writers a 1 ms heartbeat (acks within ms, not 3 s).

    Nothing changes under another RMW or when the environment names a profile already.
    """
    if (
        os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp'
        or 'FASTRTPS_DEFAULT_PROFILES_FILE' in os.environ
        or 'FASTDDS_DEFAULT_PROFILES_FILE' in os.environ
    ):
        return
    fd, path = tempfile.mkstemp(prefix='terrain_som_replay_', suffix='.xml')
    with os.fdopen(fd, 'w') as f:
        f.write(FASTDDS_PROFILE)
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = path
