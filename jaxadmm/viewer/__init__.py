"""3-D web viewer of jaxadmm runs (viser): interactive server, live view and offline HTML export."""

from .app import ViewerApp, main_view, serve, view_command
from .data import RunData, ViewerInputError, is_batch_dir, load_batch, load_run, load_runs
from .export import export_html
from .live import LiveView
from .scene import quad_pose, rotor_offsets, scene_state_at

__all__ = [
    "LiveView",
    "RunData",
    "ViewerApp",
    "ViewerInputError",
    "export_html",
    "is_batch_dir",
    "load_batch",
    "load_run",
    "load_runs",
    "main_view",
    "quad_pose",
    "rotor_offsets",
    "scene_state_at",
    "serve",
    "view_command",
]
