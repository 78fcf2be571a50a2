"""Names the official ViTacFormer and ACT code uses for files, datasets and statistics."""

STATS_FILE, NORMALIZER_FILE = "dataset_stats.pkl", "normalize.pkl"
GROUPS = ("right_arm", "right_hand", "left_arm", "left_hand", "neck")
GROUP_SIZES = (7, 21, 7, 21, 2)
STATE_KEYS = tuple(f"/state/{g}/joint_angle" for g in GROUPS)
ACTION_KEYS = tuple(f"/action/{g}/joint_angle" for g in GROUPS)
ACTION_REL_KEYS = tuple(f"{k}/rel" for k in ACTION_KEYS)
TACTILE_KEY = "/observe/tactile/total_force"
TACTILE_NEXT_KEY = f"{TACTILE_KEY}/next"
ACT_KEYS = ("qpos_mean", "qpos_std", "action_mean", "action_std")
