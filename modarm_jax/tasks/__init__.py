"""Tasks: target poses with tolerances among obstacle boxes; task files and sampling."""

from modarm_jax.tasks.obstacles import (
    BASE_KEEPOUT,
    BOX_BUCKETS,
    CELL,
    GRID_SHAPE,
    TASK_SPACE_HI,
    TASK_SPACE_LO,
    box_bucket,
    grid_to_boxes,
    inside_boxes,
    pad_box_arrays,
    pad_boxes,
    tasks_occupancy,
)
from modarm_jax.tasks.sampling import TARGET_HI, TARGET_LO, sample_tasks
from modarm_jax.tasks.task_files import load_tasks, tasks_to_json
from modarm_jax.tasks.task_set import (
    MAX_PAYLOAD,
    TASK_BUCKETS,
    Tasks,
    check_payloads,
    make_tasks,
    pad_tasks,
    task_bucket,
)

__all__ = [
    "TASK_SPACE_LO",
    "TASK_SPACE_HI",
    "CELL",
    "GRID_SHAPE",
    "BASE_KEEPOUT",
    "BOX_BUCKETS",
    "box_bucket",
    "pad_box_arrays",
    "pad_boxes",
    "inside_boxes",
    "grid_to_boxes",
    "tasks_occupancy",
    "sample_tasks",
    "TARGET_LO",
    "TARGET_HI",
    "load_tasks",
    "tasks_to_json",
    "Tasks",
    "make_tasks",
    "MAX_PAYLOAD",
    "check_payloads",
    "TASK_BUCKETS",
    "task_bucket",
    "pad_tasks",
]
