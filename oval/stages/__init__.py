"""The labeling stages, in pipeline order."""

from oval.stages.anchor import AnchorStage
from oval.stages.annotate import AnnotateStage
from oval.stages.base import ShardBatch, ShardResult, Stage
from oval.stages.describe import DescribeStage
from oval.stages.judge import JudgeStage
from oval.stages.pools import PoolsStage
from oval.stages.propose import ProposeStage

STAGES: tuple[type[Stage], ...] = (ProposeStage, AnchorStage, DescribeStage, JudgeStage, PoolsStage, AnnotateStage)

__all__ = [
    "STAGES",
    "AnchorStage",
    "AnnotateStage",
    "DescribeStage",
    "JudgeStage",
    "PoolsStage",
    "ProposeStage",
    "ShardBatch",
    "ShardResult",
    "Stage",
]
