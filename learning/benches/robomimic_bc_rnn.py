"""robomimic's own BC-RNN training loop on momart's robomimic export, for the issue's speed
comparison: the same CPU, model and data as `momart-learn train` with the cpu preset
(docs/learning.md, "Speed, measured").

What runs is robomimic's code: its SequenceDataset over the HDF5 file and a torch DataLoader,
`process_batch_for_training`, its observation encoders (VisualCore with a spatial-softmax pool and
a CropRandomizer, ScanCore), its RNN_MIMO_MLP and GMM actor, Adam, and `TrainUtils.run_epoch`,
which times each part. Only the conv trunk is defined here, as robomimic lets a backbone be: the
cpu preset's three 4x4 stride-2 convs (32, 64, 64, padding 1, ReLU). Everything else is set
through robomimic's config to the cpu preset's sizes: crops 84x112 of both cameras, 32 keypoints,
64 features per camera and for the scan (Conv1d 32/64/64, kernels 8/4/2, strides 4/2/1), proprio,
a 2-layer LSTM of 400, actor layers 300 and 400, 5 modes, batch 8 x 10 steps, lr 1e-4.

    pip install torch torchvision h5py psutil tqdm termcolor tensorboard tensorboardX imageio \
        imageio-ffmpeg matplotlib
    pip install --no-deps robomimic==0.3.0   # its egl_probe dependency (rendering only) needs cmake to build
    momart-sim export DATASET data.hdf5
    python3 learning/benches/robomimic_bc_rnn.py data.hdf5 [--steps 20] [--epochs 3] [--workers 0]
        [--cache low_dim] [--threads 2]

It prints the weights, then per epoch robomimic's timing split (data loading, batch processing,
the training step) and samples per second; the first epoch warms up.
"""

import argparse
import time

import torch
from torch import nn


def trunk_class():
    from robomimic.models.base_nets import ConvBase

    class MomartTrunk(ConvBase):
        """The cpu preset's light trunk (learning/src/model/image_encoder.rs)."""

        def __init__(self, input_channel=3):
            super().__init__()
            layers, channels = [], input_channel
            for out in (32, 64, 64):
                layers += [nn.Conv2d(channels, out, 4, 2, 1), nn.ReLU()]
                channels = out
            self.nets = nn.Sequential(*layers)

        def output_shape(self, input_shape):
            c, h, w = input_shape
            for _ in range(3):
                h, w = (h + 2 - 4) // 2 + 1, (w + 2 - 4) // 2 + 1
            return [64, h, w]

    return MomartTrunk


def patch_conv1d_base():
    """robomimic 0.3.0's Conv1dBase takes `out_channels`, `kernel_size` and `stride` as named
    arguments and then builds each nn.Conv1d from the remaining kwargs only, so every ScanCore
    fails to build. This is its __init__ with the three lists passed on."""
    from collections import OrderedDict

    from robomimic.models import base_nets

    def init(self, input_channel=1, activation="relu", out_channels=(32, 64, 64), kernel_size=(8, 4, 2),
             stride=(4, 2, 1), **conv_kwargs):
        super(base_nets.Conv1dBase, self).__init__()
        activation = base_nets.CONV_ACTIVATIONS[activation]
        conv_kwargs = dict(conv_kwargs, out_channels=out_channels, kernel_size=kernel_size, stride=stride)
        self.n_layers = len(out_channels)
        layers = OrderedDict()
        for i in range(self.n_layers):
            layer_kwargs = {k: v[i] for k, v in conv_kwargs.items()}
            layers[f"conv{i}"] = nn.Conv1d(in_channels=input_channel, **layer_kwargs)
            if activation is not None:
                layers[f"act{i}"] = activation()
            input_channel = layer_kwargs["out_channels"]
        self.nets = nn.Sequential(layers)

    base_nets.Conv1dBase.__init__ = init


def config_for(args):
    from robomimic.config import config_factory

    config = config_factory("bc")
    with config.values_unlocked():
        config.train.data = args.dataset
        config.train.output_dir = "/tmp/robomimic-bench"
        config.train.num_data_workers = args.workers
        config.train.hdf5_cache_mode = None if args.cache == "none" else args.cache
        config.train.hdf5_use_swmr = True
        config.train.hdf5_normalize_obs = False
        config.train.hdf5_filter_key = None
        config.train.seq_length = 10
        config.train.pad_seq_length = True
        config.train.frame_stack = 1
        config.train.dataset_keys = ("actions",)
        config.train.batch_size = 8
        config.train.num_epochs = args.epochs
        config.train.cuda = False
        config.experiment.validate = False
        config.experiment.rollout.enabled = False
        config.experiment.save.enabled = False
        config.experiment.logging.log_tb = False

        config.algo.optim_params.policy.learning_rate.initial = 1e-4
        config.algo.optim_params.policy.learning_rate.decay_factor = 1.0
        config.algo.optim_params.policy.regularization.L2 = 0.0
        config.algo.actor_layer_dims = (300, 400)
        config.algo.gmm.enabled = True
        config.algo.gmm.num_modes = 5
        config.algo.gmm.min_std = 0.01
        config.algo.gmm.std_activation = "softplus"
        config.algo.rnn.enabled = True
        config.algo.rnn.horizon = 10
        config.algo.rnn.hidden_dim = 400
        config.algo.rnn.rnn_type = "LSTM"
        config.algo.rnn.num_layers = 2

        modalities = config.observation.modalities.obs
        modalities.low_dim = ["proprio"]
        modalities.rgb = ["rgb", "rgb_wrist"]
        modalities.scan = ["scan"]
        rgb = config.observation.encoder.rgb
        rgb.core_class = "VisualCore"
        rgb.core_kwargs = {
            "feature_dimension": 64,
            "flatten": True,
            "backbone_class": "MomartTrunk",
            "backbone_kwargs": {},
            "pool_class": "SpatialSoftmax",
            "pool_kwargs": {"num_kp": 32, "learnable_temperature": False, "temperature": 1.0, "noise_std": 0.0},
        }
        rgb.obs_randomizer_class = "CropRandomizer"
        rgb.obs_randomizer_kwargs = {"crop_height": 84, "crop_width": 112, "num_crops": 1, "pos_enc": False}
        scan = config.observation.encoder.scan
        scan.core_class = "ScanCore"
        scan.core_kwargs = {
            "feature_dimension": 64,
            "flatten": True,
            "pool_class": None,
            "conv_activation": "relu",
            "conv_kwargs": {"out_channels": [32, 64, 64], "kernel_size": [8, 4, 2], "stride": [4, 2, 1]},
        }
    return config


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("dataset")
    parser.add_argument("--steps", type=int, default=20, help="training steps per epoch")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    parser.add_argument("--cache", default="low_dim", choices=["none", "low_dim", "all"], help="hdf5_cache_mode")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(1)

    import robomimic.models.obs_core as obs_core
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils
    import robomimic.utils.train_utils as TrainUtils
    from robomimic.algo import algo_factory
    from torch.utils.data import DataLoader

    # VisualCore builds its backbone with `eval(backbone_class)` in its own module.
    obs_core.MomartTrunk = trunk_class()
    patch_conv1d_base()
    # ScanCore's Conv1d reads a (channels, rays) scan; the export stores rays only.
    ObsUtils.ScanModality.set_obs_processor(lambda scan: scan[..., None, :])
    config = config_for(args)
    ObsUtils.initialize_obs_utils_with_config(config)
    shape_meta = FileUtils.get_shape_metadata_from_dataset(
        dataset_path=config.train.data, all_obs_keys=config.all_obs_keys, verbose=False
    )
    model = algo_factory(
        algo_name=config.algo_name,
        config=config,
        obs_key_shapes=shape_meta["all_shapes"],
        ac_dim=shape_meta["ac_dim"],
        device=torch.device("cpu"),
    )
    weights = sum(p.numel() for p in model.nets.parameters())
    t = time.perf_counter()
    trainset, _ = TrainUtils.load_data_for_training(config, obs_keys=shape_meta["all_obs_keys"])
    print(f"robomimic BC-RNN, {weights} weights; dataset loaded in {time.perf_counter() - t:.1f} s "
          f"({len(trainset)} windows, cache {args.cache}, {args.workers} workers, {args.threads} threads)")
    loader = DataLoader(
        dataset=trainset, sampler=trainset.get_dataset_sampler(), batch_size=config.train.batch_size,
        shuffle=True, num_workers=args.workers, drop_last=True,
    )
    samples = config.train.batch_size * config.train.seq_length
    for epoch in range(1, args.epochs + 1):
        t = time.perf_counter()
        log = TrainUtils.run_epoch(model=model, data_loader=loader, epoch=epoch, num_steps=args.steps)
        seconds = time.perf_counter() - t
        per_step = lambda key: 1e3 * 60 * log[f"Time_{key}"] / args.steps
        print(
            f"epoch {epoch}: {1e3 * seconds / args.steps:.0f} ms a step (data loading {per_step('Data_Loading'):.0f}, "
            f"process batch {per_step('Process_Batch'):.0f}, train batch {per_step('Train_Batch'):.0f}), "
            f"{samples * args.steps / seconds:.0f} samples/s, loss {log['Loss']:.2f}"
        )


if __name__ == "__main__":
    main()
