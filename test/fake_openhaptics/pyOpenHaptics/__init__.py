"""A stand-in for pyOpenHaptics that only records that something imported it."""
import os

_marker = os.environ.get('HAPTICSUB_FAKE_OPENHAPTICS_MARKER')
if _marker:
    with open(_marker, 'w') as fh:
        fh.write('imported')
raise ImportError('fake pyOpenHaptics: no OpenHaptics runtime here')
