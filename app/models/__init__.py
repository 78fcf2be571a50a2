"""The database tables and the API schemas built on them (SQLModel's Base/Create/Update/Public)."""

from app.models.arena import (
    Arena,
    ArenaCreate,
    ArenaDraw,
    ArenaPair,
    ArenaPolicy,
    ArenaPublic,
    ArenaTask,
    ArenaTrial,
    DrawPublic,
    PairCreate,
    PairPublic,
    PairUpdate,
    TrialIn,
)
from app.models.benchmark import Benchmark, BenchmarkCreate, BenchmarkPublic, BenchmarkUpdate
from app.models.campaign import Campaign, CampaignCreate, CampaignPublic, CampaignUpdate
from app.models.evaluation import (
    AliasUpdate,
    CheckpointArtifact,
    CheckpointFilePublic,
    CheckpointRegister,
    Dataset,
    DatasetPublic,
    DatasetRegister,
    EvaluationCreate,
    Job,
    JobPublic,
)
from app.models.grade import (
    Adjudication,
    AdjudicationCreate,
    AdjudicationPublic,
    GradeCreate,
    GradePublic,
    TrialGrade,
    TrialGrades,
    TrialGradeScore,
)
from app.models.history import HistoryEntry, HistoryPublic, ImportBatch
from app.models.outcome import CampaignTally, OutcomeCount
from app.models.policy import (
    Checkpoint,
    CheckpointCreate,
    CheckpointPublic,
    CheckpointUpdate,
    Policy,
    PolicyCreate,
    PolicyPublic,
    PolicyUpdate,
)
from app.models.schedule import (
    Schedule,
    ScheduleCreate,
    SchedulePublic,
    ScheduleSlot,
    SlotDeviation,
    SlotPublic,
)
from app.models.session import UserSession, UserSessionPublic
from app.models.site import MemberCreate, MemberPublic, ShareCreate, SharePublic, SiteMember, SitePublic, SiteShare
from app.models.snapshot import (
    Snapshot,
    SnapshotCampaign,
    SnapshotCampaignPublic,
    SnapshotCreate,
    SnapshotPublic,
)
from app.models.station import (
    CheckpointManifest,
    CheckpointPart,
    SlotAssignment,
    StageMark,
    StageMarkIn,
    StageMarkPublic,
    StageMarks,
    StationRun,
    StationRunCreate,
    StationRunPublic,
    StationSlot,
    Video,
    VideoPublic,
    VideoUpload,
    VideoUploadCreate,
    VideoUploadPublic,
)
from app.models.task import (
    Criterion,
    CriterionIn,
    CriterionPublic,
    Penalty,
    PenaltyBase,
    Stage,
    StageBase,
    StagePublic,
    Task,
    TaskCreate,
    TaskPublic,
    TaskUpdate,
)
from app.models.trial import (
    StageScore,
    StageScoreBase,
    StageScorePublic,
    Trial,
    TrialCreate,
    TrialPublic,
    TrialUpdate,
)
from app.models.user import (
    ApiToken,
    ApiTokenCreate,
    ApiTokenCreated,
    ApiTokenPublic,
    Role,
    User,
    UserCreate,
    UserPublic,
    UserUpdate,
)

__all__ = [
    "Arena", "ArenaCreate", "ArenaDraw", "ArenaPair", "ArenaPolicy", "ArenaPublic", "ArenaTask",
    "ArenaTrial", "DrawPublic", "PairCreate", "PairPublic", "PairUpdate", "TrialIn",
    "OutcomeCount",
    "CampaignTally",
    "Adjudication", "AdjudicationCreate", "AdjudicationPublic", "GradeCreate", "GradePublic",
    "TrialGrade", "TrialGradeScore", "TrialGrades",
    "AliasUpdate", "CheckpointArtifact", "CheckpointFilePublic", "CheckpointRegister", "Dataset",
    "DatasetPublic", "DatasetRegister", "EvaluationCreate", "Job", "JobPublic",
    "ApiToken", "ApiTokenCreate", "ApiTokenCreated", "ApiTokenPublic", "Benchmark",
    "BenchmarkCreate", "BenchmarkPublic", "BenchmarkUpdate", "Campaign", "CampaignCreate",
    "CampaignPublic", "CampaignUpdate", "Checkpoint", "CheckpointCreate", "CheckpointPublic",
    "CheckpointUpdate", "Criterion", "CriterionIn", "CriterionPublic", "HistoryEntry",
    "HistoryPublic", "ImportBatch", "Penalty", "PenaltyBase", "Policy", "PolicyCreate",
    "PolicyPublic", "PolicyUpdate", "Role", "Stage", "StageBase", "StagePublic", "StageScore",
    "StageScoreBase", "StageScorePublic", "Task", "TaskCreate", "TaskPublic", "TaskUpdate",
    "Trial", "TrialCreate", "TrialPublic", "TrialUpdate", "User", "UserCreate", "UserPublic",
    "UserSession", "UserSessionPublic", "UserUpdate",
    "Snapshot", "SnapshotCampaign", "SnapshotCampaignPublic", "SnapshotCreate", "SnapshotPublic",
    "MemberCreate", "MemberPublic", "ShareCreate", "SharePublic", "SiteMember", "SitePublic", "SiteShare",
    "Schedule", "ScheduleCreate", "SchedulePublic", "ScheduleSlot", "SlotDeviation", "SlotPublic",
    "CheckpointManifest", "CheckpointPart", "SlotAssignment", "StageMark", "StageMarkIn",
    "StageMarkPublic", "StageMarks", "StationRun", "StationRunCreate", "StationRunPublic",
    "StationSlot", "Video", "VideoPublic", "VideoUpload", "VideoUploadCreate", "VideoUploadPublic",
]
