"""RGB-to-event simulator (App. C): U-Net predictors of PREI / time surface from a causal RGB
history, their pseudo-event training data, training, metrics and the env event source."""
from .data import (DataConfig, EnvVideoSource, RGB2EventData, VideoSource, all_samples, build_dataset, causal_windows,
                   emulate_targets, env_source, env_video_source, sample_batch, split_ids, synthetic_source,
                   window_indices)
from .metrics import METRIC_NAMES, edge_l1, evaluate, mae, ms_ssim, ms_ssim_scales, psnr, rmse, sobel, ssim
from .train import (EVENT_SOURCES, EventSource, RGB2EventConfig, evaluate_simulator, load_simulator,
                    make_event_source, make_loss_fn, new_simulator, predict, sim_loss, train_rgb2event)
from .unet import PREI_CHANNELS, TS_CHANNELS, RGB2EventSim, UNet, UNetConfig

__all__ = [
    "DataConfig", "EnvVideoSource", "RGB2EventData", "VideoSource", "all_samples", "build_dataset", "causal_windows",
    "emulate_targets", "env_source", "env_video_source", "sample_batch", "split_ids", "synthetic_source",
    "window_indices",
    "METRIC_NAMES", "edge_l1", "evaluate", "mae", "ms_ssim", "ms_ssim_scales", "psnr", "rmse", "sobel", "ssim",
    "EVENT_SOURCES", "EventSource", "RGB2EventConfig", "evaluate_simulator", "load_simulator", "make_event_source",
    "make_loss_fn", "new_simulator", "predict", "sim_loss", "train_rgb2event",
    "PREI_CHANNELS", "TS_CHANNELS", "RGB2EventSim", "UNet", "UNetConfig",
]
