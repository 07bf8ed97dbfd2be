"""``sncm.monitor``: is each navigation command still followed? (numpy and ``sncm`` only)

One module a job:

- ``rules``: how passages are cut and measured (``PassageRules``), the features, the heading change;
- ``passage``: one passage fed frame by frame, and its ``Judgement``;
- ``reference_config``, ``reference``, ``schema``: the reference built from demonstrations, its
  typed form (``MonitorReference``, what the manifest stores) and ``upgrade`` for older ones;
- ``demonstrations``: CIL folders read for the reference (targets, the vehicle);
- ``live``: the live passage monitor and its typed verdicts;
- ``intake``: what enters it (``IntakeRules``, the repeated-frame rule) in the service and the replay;
- ``window``: the frame window (the seed's D_B histogram an operator looks at);
- ``traffic``: the traffic log's row type.

The statistics (Wilson, binomial tail, bootstrap, AUROC) are ``sncm.stats``.
"""

from sncm.monitor.intake import IntakeRules, RepeatTracker
from sncm.monitor.live import VERDICTS, CommandVerdict, PassageMonitor, SignalVerdict
from sncm.monitor.passage import Judgement, Passage, judge
from sncm.monitor.reference import build_reference, demonstration_passages, turn_percentile
from sncm.monitor.reference_config import ReferenceConfig
from sncm.monitor.rules import FEATURES, N_PEAKS, PassageRules, peaks, toward, yaw_step, yaw_steps
from sncm.monitor.schema import CommandReference, MonitorReference, upgrade
from sncm.monitor.traffic import TrafficRow, read_traffic
from sncm.monitor.window import CommandWindow, consistency_table

__all__ = [
    "FEATURES",
    "N_PEAKS",
    "VERDICTS",
    "CommandReference",
    "CommandVerdict",
    "CommandWindow",
    "IntakeRules",
    "Judgement",
    "MonitorReference",
    "Passage",
    "PassageMonitor",
    "PassageRules",
    "ReferenceConfig",
    "RepeatTracker",
    "SignalVerdict",
    "TrafficRow",
    "build_reference",
    "consistency_table",
    "demonstration_passages",
    "judge",
    "peaks",
    "read_traffic",
    "toward",
    "turn_percentile",
    "upgrade",
    "yaw_step",
    "yaw_steps",
]
