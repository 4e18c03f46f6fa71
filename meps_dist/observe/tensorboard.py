"""TensorBoard event files through the tensorboard package's own EventFileWriter and protos.

Scalars are keyed by total environment steps, so runs of different algorithms share an axis.
The resolved config goes in as a markdown text table and as hparams. On resume, the new event
file starts with a SessionLog START at the resume step: TensorBoard then drops the events of
the earlier files from that step on (the iterations after the last checkpoint, run again).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from tensorboard.compat.proto import event_pb2, summary_pb2
from tensorboard.compat.proto.tensor_pb2 import TensorProto
from tensorboard.compat.proto.tensor_shape_pb2 import TensorShapeProto
from tensorboard.plugins.hparams import api_pb2, metadata as hparams_metadata, plugin_data_pb2
from tensorboard.summary.writer.event_file_writer import EventFileWriter

# metrics.jsonl key -> TensorBoard tag (stable namespaces; a missing or null metric is skipped)
SCALAR_TAGS = {
    "eval_return": "eval/return",
    "eval_episode_length": "eval/episode_length",
    "train_return_mean": "train/return_mean",
    "train_return_max": "train/return_max",
    "train_return_std": "train/return_std",
    "entropy_bonus_mean": "train/entropy_bonus",
    "train_episode_length": "train/episode_length",
    "fitness_mean": "train/fitness_mean",
    "delta_R": "train/delta_R",
    "steps_per_s": "perf/steps_per_s",
    "iteration_s": "perf/iteration_s",
    "idle_fraction": "perf/idle_fraction",
    "episodes": "counts/episodes",
    "iteration": "counts/iterations",
    "mu_norm": "policy/mu_norm",
    "step_norm": "policy/step_norm",
    "cma_sigma": "policy/cma_sigma",
}


def _flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


class TensorBoardWriter:
    def __init__(self, logdir: str | Path, purge_step: int | None = None):
        self.writer = EventFileWriter(str(logdir), flush_secs=10)
        if purge_step is not None:
            self._event(
                event_pb2.Event(step=purge_step, session_log=event_pb2.SessionLog(status=event_pb2.SessionLog.START))
            )

    def _event(self, event: event_pb2.Event) -> None:
        event.wall_time = event.wall_time or time.time()
        self.writer.add_event(event)

    def _summary(self, summary: summary_pb2.Summary, step: int) -> None:
        self._event(event_pb2.Event(step=int(step), summary=summary))

    def scalars(self, row: dict[str, Any], step: int) -> None:
        values = [
            summary_pb2.Summary.Value(tag=tag, simple_value=float(row[key]))
            for key, tag in SCALAR_TAGS.items()
            if row.get(key) is not None
        ]
        self._summary(summary_pb2.Summary(value=values), step)

    def text(self, tag: str, markdown: str, step: int = 0) -> None:
        tensor = TensorProto(
            dtype=7, string_val=[markdown.encode()], tensor_shape=TensorShapeProto(dim=[TensorShapeProto.Dim(size=1)])
        )  # 7 = DT_STRING
        metadata = summary_pb2.SummaryMetadata(plugin_data=summary_pb2.SummaryMetadata.PluginData(plugin_name="text"))
        self._summary(
            summary_pb2.Summary(value=[summary_pb2.Summary.Value(tag=tag, metadata=metadata, tensor=tensor)]), step
        )

    def config(self, config: dict[str, Any]) -> None:
        """The resolved config as a markdown table (text) and as hparams (scalars, strings, bools)."""
        flat = _flatten({"run": config.get("run", {}), "algo": config.get("algo", {})})
        table = "| key | value |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in flat.items())
        self.text("config/resolved", table)
        hparams = {k: v for k, v in flat.items() if isinstance(v, (bool, int, float, str))}
        infos = [
            api_pb2.HParamInfo(
                name=k,
                type={bool: api_pb2.DATA_TYPE_BOOL, str: api_pb2.DATA_TYPE_STRING}.get(
                    type(v), api_pb2.DATA_TYPE_FLOAT64
                ),
            )
            for k, v in hparams.items()
        ]
        metrics = [api_pb2.MetricInfo(name=api_pb2.MetricName(tag=tag)) for tag in ("eval/return", "train/return_mean")]
        experiment = plugin_data_pb2.HParamsPluginData(
            version=hparams_metadata.PLUGIN_DATA_VERSION,
            experiment=api_pb2.Experiment(hparam_infos=infos, metric_infos=metrics),
        )
        session = plugin_data_pb2.HParamsPluginData(version=hparams_metadata.PLUGIN_DATA_VERSION)
        session.session_start_info.start_time_secs = time.time()
        for key, value in hparams.items():
            if isinstance(value, bool):
                session.session_start_info.hparams[key].bool_value = value
            elif isinstance(value, str):
                session.session_start_info.hparams[key].string_value = value
            else:
                session.session_start_info.hparams[key].number_value = float(value)
        for tag, data in (
            (hparams_metadata.EXPERIMENT_TAG, experiment),
            (hparams_metadata.SESSION_START_INFO_TAG, session),
        ):
            meta = summary_pb2.SummaryMetadata(
                plugin_data=summary_pb2.SummaryMetadata.PluginData(
                    plugin_name=hparams_metadata.PLUGIN_NAME, content=data.SerializeToString()
                )
            )
            self._summary(summary_pb2.Summary(value=[summary_pb2.Summary.Value(tag=tag, metadata=meta)]), 0)

    def flush(self) -> None:
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
