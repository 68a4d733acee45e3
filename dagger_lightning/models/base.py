"""``PolicyModule``: what every driving policy shares.

A policy maps env-native frames (uint8, ``[B, 96, 96, 3]``) to logits over the
action set's heads. Normalisation and resizing happen inside ``forward`` so a
checkpoint carries its own preprocessing; ``act`` is the rollout interface and
returns CarRacing actions. The network under the heads is a plain ``nn.Module``
trunk (preprocessed frames -> flat features; ``components/trunks.py``): the named
policies build theirs, and ``PolicyModule(trunk=...)`` takes any, as
lightning-hydra-template injects its ``net``::

    python -m dagger_lightning fit --config configs/quickstart.yaml \
        --model PolicyModule --model.trunk ConvTrunk --model.trunk.channels "[8, 16, 32, 64]"

Train one from the command line::

    python -m dagger_lightning fit --config configs/quickstart.yaml --model FeedForwardPolicy
"""

from __future__ import annotations

import copy
import functools
import importlib
import inspect
import math
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torchmetrics.classification import MulticlassAccuracy

from dagger_lightning.actions import FACTORISED, STEERING_DECODES, ActionSet
from dagger_lightning.models.components.augment import RandomConvolution, build_augmentation
from dagger_lightning.models.components.trunks import ConvTrunk, grouped_trunks

FRAME_SIZE = 96  # CarRacing's observation is 96x96x3
INITS = ("xavier", "kaiming")
CLASS_WEIGHTINGS = ("none", "inverse-sqrt", "inverse-sqrt-pedal")
# Momentum of the running class counts behind ``class_weighting="inverse-sqrt"`` (and ``-pedal``).
_COUNT_MOMENTUM = 0.99
STAGES = ("train", "val")
# Input normalisations. ``fixed``: (x - 0.5) / 0.25 for every frame. ``frame``: each
# frame's channels standardised by their own mean and std, the std clamped at
# _FRAME_MIN_STD: gymnasium's normal road and grass share R and B, and below the
# clamp those channels would hold nothing but amplified tile noise (docs/design.md:
# clamps 0.02 / 0.1 measured, 0.1 kept normal colours drivable). ``playfield``: the same,
# with the statistics taken over the road view only, without the HUD's black strip (the
# bottom eighth of the frame) and the car (both the same in every frame): on a road near its
# background's colour those two held most of a channel's spread, so ``frame`` divided the
# road's faint edge by the HUD's contrast.
NORMALIZATIONS = ("fixed", "frame", "playfield")
_FRAME_MIN_STD = 0.1
# The HUD's rows and the car's box in CarRacing's 96x96 frame (the car stays put on screen),
# as fractions of the frame; measured on gymnasium's frames (tests/test_augment.py checks them).
_HUD_TOP = 84 / FRAME_SIZE
_CAR_ROWS = (66 / FRAME_SIZE, 78 / FRAME_SIZE)
_CAR_COLUMNS = (44 / FRAME_SIZE, 52 / FRAME_SIZE)
# Devices whose torch has a fused AdamW kernel (``configure_optimizers``); others keep the default.
_FUSED_ADAM_DEVICES = ("cpu", "cuda")
# netrand's test-time draws (``evaluate --test_draws``): a fresh filter each call, on every frame.
_TEST_DRAW = RandomConvolution(p=1.0)


def frame_by_frame(fn, frames: torch.Tensor):
    """``fn(frames)`` (a tensor, or lists of them, each ``[B, ...]``) with each frame run alone on the
    CPU; at once on an accelerator.

    A CPU forward pass over several frames gives each one other last bits than a pass over it
    alone (~4e-8 in the logits; the attention CNNs' features move with the frame's row in the
    batch), enough to flip an argmax near a tie and change the drive. The episodes a rollout
    drives, and an evaluation's returns, would then depend on which episodes shared a worker
    with which: on the env count, and on which worker asked for the next seed first. Alone,
    a frame's action is the same whatever runs beside it (docs/design.md, "The loop").
    """
    if frames.device.type != "cpu" or len(frames) <= 1:
        return fn(frames)
    return _joined([fn(frames[i : i + 1]) for i in range(len(frames))])


def _tensor_states(tensors: list[torch.Tensor]) -> list[tuple[int, int]]:
    """Where each tensor's storage lies and how often it was changed in place: equal lists, same values."""
    return [(t.data_ptr(), t._version) for t in tensors]


def _joined(parts: list):
    """Per-frame outputs (tensors, or equally nested lists of them) joined along the batch."""
    if isinstance(parts[0], torch.Tensor):
        return torch.cat(parts)
    return [_joined(list(group)) for group in zip(*parts, strict=True)]


@contextmanager
def evaluating(module: torch.nn.Module):
    """Eval mode inside the block, the module's mode restored after.

    Already in eval mode it walks nothing: switching a policy's mode walks every
    submodule twice (and hashes its metrics), which cost about 1 ms per rollout
    step when every ``act`` switched (the rollouts hold the policy in eval mode).
    """
    if not module.training:
        yield
        return
    module.eval()
    try:
        yield
    finally:
        module.train()


@contextmanager
def steering_read_as(policy: torch.nn.Module, decode: str | None):
    """``policy.act`` reads its steering head as ``decode`` inside the block (None: as it is).

    An attribute, not the hyperparameter: a checkpoint written inside the block records
    the policy's own ``steering_decode``.
    """
    if decode is None:
        yield
        return
    if decode not in STEERING_DECODES:
        raise ValueError(f"Unknown steering decode {decode!r}; valid: {', '.join(STEERING_DECODES)}.")
    before, policy.steering_override = policy.steering_override, decode
    try:
        yield
    finally:
        policy.steering_override = before


@contextmanager
def seeded_draws(keys: list[int], device: torch.device | None = None):
    """Torch's global generator, forked and seeded from ``keys`` alone inside the block.

    The CPU generator (and ``device``'s, if not the CPU) is restored after, so what the
    block draws depends on the keys only, and what runs after it sees no difference.
    """
    on_cpu = device is None or device.type == "cpu"
    seed = int(np.random.SeedSequence(keys).generate_state(1)[0])
    with torch.random.fork_rng(devices=[] if on_cpu else [device], device_type=None if on_cpu else device.type):
        # Not torch.manual_seed: on a CPU-only run it also queues a seed for each absent
        # accelerator, with a formatted stack trace each time (~1 ms a training batch).
        torch.default_generator.manual_seed(seed)
        if not on_cpu:
            torch.get_device_module(device.type).manual_seed_all(seed)
        yield


def reads_steering_classes(policy: torch.nn.Module) -> bool:
    """Whether the policy acts through ``PolicyModule.act``'s steering classes (PilotNet regresses)."""
    return isinstance(policy, PolicyModule) and type(policy).act is PolicyModule.act


class PolicyModule(L.LightningModule):
    """Base of the policy architectures.

    Args:
        action_mode: ``factorised`` (steering x pedal heads) or ``steering-only``.
        steering_buckets: number of steering classes (the paper used 20).
        steer_limit: steering of the outermost bucket, in (0, 1].
        gas: gas pedal of the ``gas`` class, or a list of levels (one pedal class each).
        brake: brake pedal of the ``brake`` class, or a list of levels.
        input_size: side the frame is resized to inside the model; 48 trains 3x
            faster than 96 with no loss in driving (docs/design.md).
        hidden: width of the fully connected layer before the heads.
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay (the paper's L2 regularisation).
        dropout: dropout before and after the hidden layer, in [0, 1).
        init: weight initialisation, ``xavier`` (the paper's) or ``kaiming``.
        class_weighting: ``none``, ``inverse-sqrt`` (cross-entropy weights
            proportional to 1/sqrt of each class's running frequency, so that rare
            hard-steering, braking and coasting classes count more) or
            ``inverse-sqrt-pedal`` (the same on the pedal head only; the steering
            head's classes count alike).
        jitter: strength of batch-wise colour and brightness jitter in training
            (0 disables it); 0.2 shifts brightness by up to +-20%.
        augment: training-only augmentations, applied in this order:
            ``jitter`` (kornia colour jitter, hue included), ``grayscale``,
            ``netrand`` (a fresh random 3x3 conv per batch, Lee et al. 2020),
            ``shift`` (DrQ's random shift); e.g. ``[netrand, shift]``.
        consistency: weight of a feature-consistency loss in training (SODA/SECANT
            style): each batch is augmented twice, and one minus the cosine similarity
            of the trunk's features of the two views is added to the loss, so that
            the trunk learns to ignore what the augmentations change. 0 (the default)
            trains on one view; needs an augmentation and a one-head policy. Its
            training steps call the trunk directly, so ``compile`` does not wrap them.
        normalize: input normalisation, ``fixed`` ((x - 0.5) / 0.25), ``frame``
            (each frame's channels standardised by their own mean and std) or
            ``playfield`` (the same, with the mean and std taken without the HUD and the car).
        steering_decode: how ``act`` turns the steering head into a command:
            ``expected`` (its probabilities times the buckets' steering, so a learner
            torn between 0 and 0.2 steers 0.1, as the expert's small corrections do),
            ``local`` (the same over the most likely bucket and its two neighbours
            only, so an unsure head's far buckets do not pull the command toward
            straight ahead) or ``argmax`` (the most likely bucket; what checkpoints
            written before this option did). Training and the labels are the same either way;
            docs/design.md ("Steering between the buckets") has the measurements.
        channels_last: keep conv weights and inputs in channels-last memory
            format (often faster on GPUs with tensor cores; see bench/models.py
            for this machine). bf16 is the Trainer's ``--trainer.precision bf16-mixed``.
        compile: ``torch.compile`` the forward pass; the first batches pay the
            compile time (tens of seconds), so it pays off only on long runs.
        ensemble: K heads on the shared trunk, each initialised and trained on its
            own (a deep ensemble of heads); the policy acts on their mean
            log-probabilities and ``act_with_doubt`` reports how much they disagree
            (``--dagger.method ensemble-dagger`` gates on it). 1 = one head. An
            ensemble trains through ``member_logits``, which ``compile`` does not wrap.
        ensemble_trunks: with ``ensemble`` K >= 2, each head gets its own copy of
            the trunk, initialised on its own: K whole networks trained on the same
            batches, a deep ensemble inside one run (K times the training and
            inference cost). Off: the heads share one trunk. ``attention_maps``
            shows the first member's gates.
        trunk: the network under the heads, for ``PolicyModule`` itself (the named
            policies build their own): any ``nn.Module`` from ``[B, 3, S, S]`` to
            features. A checkpoint rebuilds it from its class and ``init_args``
            (which the trunks of ``components/trunks.py`` keep).
    """

    def __init__(
        self,
        action_mode: str = FACTORISED,
        steering_buckets: int = 11,
        steer_limit: float = 1.0,
        gas: float | list[float] = 0.5,
        brake: float | list[float] = 0.4,
        input_size: int = 48,
        hidden: int = 256,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        dropout: float = 0.0,
        init: str = "xavier",
        class_weighting: str = "none",
        jitter: float = 0.0,
        augment: list[str] | None = None,
        consistency: float = 0.0,
        normalize: str = "fixed",
        steering_decode: str = "expected",
        channels_last: bool = False,
        compile: bool = False,
        ensemble: int = 1,
        ensemble_trunks: bool = False,
        trunk: nn.Module | None = None,
    ) -> None:
        super().__init__()
        if ensemble < 1:
            raise ValueError(f"ensemble must be at least 1 (heads), got {ensemble}.")
        if ensemble_trunks and ensemble < 2:
            raise ValueError(
                f"ensemble_trunks needs an ensemble of at least 2 members (--model.ensemble), got {ensemble}."
            )
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}.")
        if init not in INITS:
            raise ValueError(f"Unknown init {init!r}; valid: {', '.join(INITS)}.")
        if class_weighting not in CLASS_WEIGHTINGS:
            raise ValueError(f"Unknown class_weighting {class_weighting!r}; valid: {', '.join(CLASS_WEIGHTINGS)}.")
        if not 16 <= input_size <= FRAME_SIZE:
            raise ValueError(f"input_size must be in [16, {FRAME_SIZE}], got {input_size}.")
        if lr <= 0 or weight_decay < 0 or jitter < 0 or hidden < 1:
            raise ValueError(
                f"lr must be > 0 and weight_decay, jitter >= 0, hidden >= 1; got lr={lr}, "
                f"weight_decay={weight_decay}, jitter={jitter}, hidden={hidden}."
            )
        if normalize not in NORMALIZATIONS:
            raise ValueError(f"Unknown normalize {normalize!r}; valid: {', '.join(NORMALIZATIONS)}.")
        if steering_decode not in STEERING_DECODES:
            raise ValueError(f"Unknown steering_decode {steering_decode!r}; valid: {', '.join(STEERING_DECODES)}.")
        self.augmentation = build_augmentation(augment or ())
        # The augmentations' draws come from (augmentation_seed, step, rank, view) alone, so a
        # resumed run draws what the uninterrupted one drew; the DAgger callback sets the run's seed.
        self.augmentation_seed = 0
        # ``evaluate --test_draws K`` sets it: act on the mean over K random convolutions of each frame.
        self.test_draws = 0
        self.steering_override: str | None = None  # ``steering_read_as`` sets it for a block
        if consistency < 0 or (consistency > 0 and (ensemble > 1 or not (len(self.augmentation) or jitter > 0))):
            raise ValueError(
                f"consistency must be >= 0, and above 0 it needs an augmentation (--model.augment or jitter) "
                f"and a one-head policy; got consistency={consistency}, augment={list(augment or [])}, "
                f"jitter={jitter}, ensemble={ensemble}."
            )
        self.save_hyperparameters(ignore=["trunk"])  # a module is no hyperparameter: the checkpoint records it
        self.action_set = ActionSet(action_mode, steering_buckets, steer_limit, gas, brake)
        if class_weighting == "inverse-sqrt-pedal" and not self.action_set.predicts_pedals:
            raise ValueError(
                f"class_weighting 'inverse-sqrt-pedal' weighs the pedal head, and action_mode {action_mode!r} "
                "has none; use 'inverse-sqrt' or 'none'."
            )
        # Each bucket's steering, on the model's device: built once, not per rollout step. A copy
        # (torch.tensor), since the set's array is read-only and as_tensor would warn on every policy.
        steering = torch.tensor(self.action_set.steering_values, dtype=torch.float32)
        self.register_buffer("steering_values", steering, persistent=False)
        if trunk is not None:
            if type(self) is not PolicyModule:
                raise ValueError(f"{type(self).__name__} builds its own trunk; pass trunk to PolicyModule itself.")
            self.trunk = trunk
            self._build_head()
        elif type(self) is PolicyModule:
            raise ValueError(
                "PolicyModule needs a trunk: --model.trunk CLASS (e.g. ConvTrunk, components/trunks.py), "
                "or a named architecture such as --model feedforward."
            )

    # -- construction (called by subclasses) --------------------------------------
    def _feature_size(self) -> int:
        """Width of the trunk's flat features at the model's input size."""
        with torch.no_grad():
            probe = torch.zeros(2, 3, self.hparams.input_size, self.hparams.input_size)
            return self.features(probe).shape[1]

    def _build_head(self) -> None:
        """Add dropout + FC + one linear head per action head (classification), metrics, and init."""
        features = self._feature_size()
        self.head = self._make_head(features)
        if self.ensemble_size > 1:  # only then: one-head checkpoints keep their keys
            self.ensemble_heads = nn.ModuleList(self._make_head(features) for _ in range(self.ensemble_size - 1))
        if self.hparams.get("ensemble_trunks", False):  # copies of the fresh trunk; init_weights draws each anew
            self.ensemble_trunks = nn.ModuleList(copy.deepcopy(self.trunk) for _ in range(self.ensemble_size - 1))
        # ModuleDict keys may not shadow Module attributes such as ``train``.
        self.metrics = nn.ModuleDict(
            {
                f"{stage}_acc": nn.ModuleList(
                    MulticlassAccuracy(num_classes=k, average="micro") for k in self.action_set.head_sizes
                )
                for stage in STAGES
            }
        )
        for i, k in enumerate(self.action_set.head_sizes):
            self.register_buffer(f"class_counts_{i}", torch.ones(k), persistent=True)
        self._finish_build()

    def _finish_build(self) -> None:
        """Initialise the weights and set the memory format; the last step of every subclass's build."""
        self.init_weights()
        if self.hparams.channels_last:
            self.to(memory_format=torch.channels_last)
        self._compiled_forward = None

    def __getstate__(self) -> dict:
        """Lightning's state (the trainer dropped) without the compiled forward, which cannot be
        pickled: env workers get a copy of the learner by pickle, and compile their own on use."""
        state = super().__getstate__()
        state["_compiled_forward"] = None
        state.pop("_grouped", None)  # rebuilt on first use from the weights that travel
        return state

    def _make_head(self, features: int) -> nn.Module:
        return nn.Sequential(
            nn.Dropout(self.hparams.dropout),
            nn.Linear(features, self.hparams.hidden),
            nn.ReLU(inplace=True),
            nn.Dropout(self.hparams.dropout),
            nn.Linear(self.hparams.hidden, self.output_size),
        )

    @property
    def output_size(self) -> int:
        return sum(self.action_set.head_sizes)

    @property
    def ensemble_size(self) -> int:
        return int(self.hparams.get("ensemble", 1))

    def init_weights(self) -> None:
        """(Re)initialise every convolution and linear layer by ``init`` (``reinit_each_round`` calls it)."""
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                if self.hparams.init == "xavier":
                    nn.init.xavier_uniform_(m.weight)
                else:
                    nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    # -- inference -----------------------------------------------------------------
    def unit_frames(self, frames: torch.Tensor, resize: bool = True) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` (env-native) or float ``[B, 3, H, W]`` in [0, 1] -> float
        ``[B, 3, H, W]`` in [0, 1], at the model's input size unless ``resize`` is False."""
        if frames.dtype == torch.uint8:
            frames = frames.permute(0, 3, 1, 2).float().div_(255.0)
        size = self.hparams.input_size
        if resize and frames.shape[-1] != size:
            frames = _area_resize(frames, size)
        return frames

    def preprocess(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` (env-native) or float ``[B, 3, H, W]`` in [0, 1] -> model input."""
        frames = self.unit_frames(frames)
        if self.hparams.normalize != "fixed":
            frames = _standardised(frames, playfield=self.hparams.normalize == "playfield")
        else:
            frames = (frames - 0.5) / 0.25
        if self.hparams.channels_last:
            frames = frames.contiguous(memory_format=torch.channels_last)
        return frames

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Preprocessed input -> flat feature vector; subclasses may override."""
        return torch.flatten(self.trunk(x), 1)

    def forward(self, frames: torch.Tensor) -> list[torch.Tensor]:
        """Frames -> a list of output tensors: one logit tensor per action head (the
        classification policies) or the one continuous action (PilotNet)."""
        if self.hparams.compile:
            if self._compiled_forward is None:  # compiled on first use, not pickled into checkpoints
                self._compiled_forward = torch.compile(self._logits)
            return self._compiled_forward(frames)
        return self._logits(frames)

    def _logits(self, frames: torch.Tensor) -> list[torch.Tensor]:
        members = self.member_logits(frames)
        if len(members) == 1:
            return members[0]
        return _ensemble_mean(members)

    def member_logits(self, frames: torch.Tensor) -> list[list[torch.Tensor]]:
        """Frames -> per ensemble head, one logit tensor per action head (one entry without an ensemble)."""
        x = self.preprocess(frames)
        heads = [self.head, *getattr(self, "ensemble_heads", [])]
        sizes = list(self.action_set.head_sizes)
        if hasattr(self, "ensemble_trunks"):  # each head on its own trunk
            features = self._member_features(x)
        else:
            features = [self.features(x)] * len(heads)
        return [list(torch.split(head(f), sizes, dim=1)) for f, head in zip(features, heads, strict=True)]

    def _member_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Each ensemble trunk's flat features. In eval mode without autograd (rollouts, validation,
        ``evaluate``), ConvTrunks run as one grouped stack; the stack's weights are copies, so a
        gradient would not reach the trunks' own."""
        trunks = [self.trunk, *self.ensemble_trunks]
        stack = None if self.training or torch.is_grad_enabled() else self._grouped_stack(trunks)
        if stack is None:
            return [torch.flatten(trunk(x), 1) for trunk in trunks]
        return [torch.flatten(part, 1) for part in stack(x).chunk(len(trunks), dim=1)]

    def _grouped_stack(self, trunks: list[nn.Module]) -> nn.Sequential | None:
        """``grouped_trunks`` of the ensemble's trunks when all are ConvTrunks (else None), built once and
        rebuilt after any in-place change to their weights or batch-norm statistics (an optimiser step,
        a training forward, ``load_state_dict``: their version counters move) or a move (``to``: their
        storage does)."""
        if any(type(trunk) is not ConvTrunk for trunk in trunks):
            return None
        cached = self.__dict__.get("_grouped")
        if cached is not None and _tensor_states(cached[0]) == cached[1]:
            return cached[2]
        tensors = [t for trunk in trunks for t in (*trunk.parameters(), *trunk.buffers())]
        stack = grouped_trunks(trunks)
        self.__dict__["_grouped"] = (tensors, _tensor_states(tensors), stack)
        return stack

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Env-native frames uint8 ``[B, 96, 96, 3]`` -> CarRacing actions float32 ``[B, 3]``.

        In steering-only mode gas and brake are 0: the rollout's cruise control sets them.
        """
        with evaluating(self):
            return self._actions(self._decoded(obs))

    @torch.no_grad()
    def log_probabilities(self, obs: np.ndarray) -> list[torch.Tensor]:
        """What ``act`` decodes, as distributions: per action head, log-probabilities
        ``[B, classes]`` of env-native frames (over netrand's draws with ``test_draws``)."""
        if not reads_steering_classes(self):
            raise TypeError(f"{type(self).__name__} regresses its action; it has no classes to give probabilities of.")
        with evaluating(self):
            outputs = self._decoded(obs)
            return outputs if self.test_draws else [head.log_softmax(dim=1) for head in outputs]

    def _decoded(self, obs: np.ndarray) -> list[torch.Tensor]:
        """Per action head, what ``act`` decodes for env-native frames: the logits, or with
        ``test_draws`` the mean log-probabilities over netrand's draws."""
        if self.test_draws:
            return self._drawn_logits(self.env_frames(obs), self.test_draws)
        return frame_by_frame(self, self.env_frames(obs))

    def env_frames(self, obs: np.ndarray) -> torch.Tensor:
        """Env-native frames (uint8 ``[B, 96, 96, 3]``, numpy) as a tensor on the policy's device."""
        return torch.from_numpy(np.ascontiguousarray(obs)).to(self.device)

    def _drawn_logits(self, frames: torch.Tensor, draws: int) -> list[torch.Tensor]:
        """Per action head, the mean log-probabilities over ``draws`` random convolutions of
        the frames (netrand's Monte Carlo test-time average, Lee et al. 2020), in one batch."""
        x = self.unit_frames(frames)
        logits = self(torch.cat([_TEST_DRAW(x) for _ in range(draws)]))
        return [head.log_softmax(dim=1).unflatten(0, (draws, len(x))).mean(dim=0) for head in logits]

    @property
    def steering_decode(self) -> str:
        """How ``act`` reads the steering head now: ``steering_read_as``'s decode inside its
        block, else the policy's own."""
        return self.steering_override or self.hparams.get("steering_decode", "argmax")

    def _actions(self, logits: list[torch.Tensor]) -> np.ndarray:
        """One logit tensor per action head -> CarRacing actions, steering as ``steering_decode`` says."""
        labels = torch.stack([head.argmax(dim=1) for head in logits], dim=1)
        actions = self.action_set.decode(labels.cpu().numpy())
        decode = self.steering_decode
        if decode != "argmax":
            probabilities = logits[0].float().softmax(dim=1)
            if decode == "local":  # the most likely bucket and its two neighbours only
                buckets = torch.arange(probabilities.shape[1], device=probabilities.device)
                probabilities = probabilities * ((buckets[None, :] - labels[:, :1]).abs() <= 1)
                probabilities = probabilities / probabilities.sum(dim=1, keepdim=True)
            actions[:, 0] = (probabilities @ self.steering_values.float()).cpu().numpy()
        return actions

    @torch.no_grad()
    def act_with_doubt(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``act``'s actions and the ensemble's doubt per frame: the std over its heads of
        each head's expected steering (its probabilities times the buckets' steering),
        in steering units; 0 = the heads agree. Continuous, so a quantile of it is exact."""
        if self.ensemble_size < 2:
            raise ValueError("act_with_doubt needs an ensemble; build the policy with ensemble >= 2.")
        with evaluating(self):
            members = frame_by_frame(self.member_logits, self.env_frames(obs))
        expected = torch.stack([m[0].softmax(dim=1) @ self.steering_values for m in members])  # [heads, B]
        doubt = expected.std(dim=0, unbiased=False).cpu().numpy()
        return self._actions(_ensemble_mean(members)), doubt

    # -- training ------------------------------------------------------------------
    def augment(self, frames: torch.Tensor, view: int = 0) -> torch.Tensor:
        """Training augmentation of float frames in [0, 1]: ``jitter``, then the named ``augment`` list.

        kornia and the jitter draw from torch's global generator; here it is forked and
        seeded from the run's seed, the optimiser step, the rank and the view, so the
        draws depend on nothing that ran before (a resume, a validation, a loader).
        """
        if self.hparams.jitter <= 0 and len(self.augmentation) == 0:
            return frames
        draw = [self.augmentation_seed, self.global_step, self.global_rank, view]  # both 0 without a trainer
        with seeded_draws(draw, frames.device):
            return self.augmentation(self._jitter(frames))

    def _jitter(self, frames: torch.Tensor) -> torch.Tensor:
        """Batch-wise colour and brightness jitter (``--model.jitter``)."""
        strength = self.hparams.jitter
        if strength <= 0:
            return frames
        b = frames.shape[0]
        brightness = 1.0 + strength * (2 * torch.rand(b, 1, 1, 1, device=frames.device) - 1)
        colour = 0.5 * strength * (2 * torch.rand(b, 3, 1, 1, device=frames.device) - 1)
        return (frames * brightness + colour).clamp_(0.0, 1.0)

    def batch_frames(self, batch: dict[str, torch.Tensor], stage: str) -> torch.Tensor:
        """The batch's uint8 frames as float [B, 3, H, W] in [0, 1], augmented in training.

        Named augmentations run at the model's input size (resized first): at 48x48
        they cost a quarter of what they cost on the 96x96 frame.
        """
        frames = self._unaugmented(batch, stage)
        return self.augment(frames) if stage == "train" else frames

    def _unaugmented(self, batch: dict[str, torch.Tensor], stage: str) -> torch.Tensor:
        """``batch_frames`` before the augmentations (resized already where named ones will run)."""
        return self.unit_frames(batch["frames"], resize=stage == "train" and len(self.augmentation) > 0)

    def log_loss(self, stage: str, loss: torch.Tensor) -> None:
        self.log(f"{stage}/loss", loss, on_step=stage == "train", on_epoch=True, prog_bar=True)

    def model_step(self, batch: dict[str, torch.Tensor], stage: str) -> torch.Tensor:
        two_views = stage == "train" and self.hparams.get("consistency", 0.0) > 0
        if two_views:  # two draws of the augmentations on frames converted once
            clean = self._unaugmented(batch, stage)
            frames, second = self.augment(clean), self.augment(clean, view=1)
        else:
            frames = self.batch_frames(batch, stage)
        labels = batch["labels"]
        loss = torch.zeros((), device=frames.device)
        if self.ensemble_size > 1:  # every head learns from the whole batch; the metrics judge their mean
            members = self.member_logits(frames)
            for i in range(len(members[0])):
                weight = self._class_weights(i, labels[:, i], stage)
                loss = loss + sum(F.cross_entropy(m[i], labels[:, i], weight=weight) for m in members) / len(members)
            logits = _ensemble_mean(members)
        elif two_views:
            logits, distance = self._two_views(frames, second)
            loss = loss + self.hparams.consistency * distance
            self.log("train/consistency", distance, on_step=False, on_epoch=True)
        else:
            logits = self(frames)
        for i, head_logits in enumerate(logits):
            target = labels[:, i]
            if self.ensemble_size == 1:
                loss = loss + F.cross_entropy(head_logits, target, weight=self._class_weights(i, target, stage))
            self.metrics[f"{stage}_acc"][i].update(head_logits, target)  # logged at the epoch's end
        self.log_loss(stage, loss)
        return loss

    def on_train_epoch_end(self) -> None:
        self._log_accuracy("train")

    def on_validation_epoch_end(self) -> None:
        self._log_accuracy("val")

    def _log_accuracy(self, stage: str) -> None:
        """Each head's accuracy over the epoch, as Lightning would log the Metric itself with
        ``on_epoch=True``, but once: a Metric logged every step costs Lightning a move of its
        states per call (~10% of the quickstart's training loop on one core)."""
        metrics = getattr(self, "metrics", None)  # PilotNet regresses: no accuracies
        if metrics is None:
            return
        for name, metric in zip(self.action_set.head_names, metrics[f"{stage}_acc"]):
            if metric.update_count:
                self.log(f"{stage}/acc_{name}", metric.compute())
            metric.reset()

    def _two_views(self, first: torch.Tensor, second: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """The first view's logits, and the mean cosine distance between the two views' features."""
        # Two passes, not one of both: batch norm then sees each view's batch alone, as without the loss.
        a, b = (self.features(self.preprocess(view)) for view in (first, second))
        logits = list(torch.split(self.head(a), list(self.action_set.head_sizes), dim=1))
        return logits, (1.0 - F.cosine_similarity(a, b, dim=1)).mean()

    def _class_weights(self, head: int, target: torch.Tensor, stage: str) -> torch.Tensor | None:
        weighting = self.hparams.class_weighting
        if weighting == "none" or (weighting == "inverse-sqrt-pedal" and self.action_set.head_names[head] != "pedal"):
            return None
        counts = getattr(self, f"class_counts_{head}")
        if stage == "train":
            batch_counts = torch.bincount(target, minlength=counts.numel()).float()
            counts.mul_(_COUNT_MOMENTUM).add_(batch_counts * (1 - _COUNT_MOMENTUM))
        weight = counts.clamp_min(1e-3).rsqrt()
        return weight * (weight.numel() / weight.sum())

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        loss = self.model_step(batch, "train")
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"Training loss became {loss.item()} at epoch {self.current_epoch}, batch {batch_idx}; "
                "training stopped and the last checkpoint is kept (try a lower --model.lr)."
            )
        return loss

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        return self.model_step(batch, "val")

    def configure_optimizers(self) -> torch.optim.Optimizer:
        # Fused: one kernel updates every parameter. On the CPU the default runs ~8 tensor
        # ops per parameter, each paying torch's dispatch: 0.91 against 0.24 ms a step for
        # the quickstart's feed-forward CNN on 2 cores (bench/training.py, 2026-12-20); the
        # two agree to ~5e-8. Not under a gradient scaler (16-mixed): Lightning refuses to
        # clip a fused optimiser's gradients, and an unfused checkpoint's state would not resume.
        scaled = self._trainer is not None and getattr(self._trainer.precision_plugin, "scaler", None) is not None
        return torch.optim.AdamW(
            self.parameters(),
            lr=self.hparams.lr,
            weight_decay=self.hparams.weight_decay,
            fused=(self.device.type in _FUSED_ADAM_DEVICES and not scaled) or None,
        )

    # -- checkpoints -----------------------------------------------------------------
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["policy_class"] = f"{type(self).__module__}.{type(self).__qualname__}"
        checkpoint["action_set"] = asdict(self.action_set)
        if self.trunk_spec() is not None:
            checkpoint["trunk"] = self.trunk_spec()

    def trunk_spec(self) -> dict[str, Any] | None:
        """An injected trunk's class and ``init_args`` (what rebuilds it); None for a named policy."""
        if type(self) is not PolicyModule:
            return None
        trunk = type(self.trunk)
        return {
            "class_path": f"{trunk.__module__}.{trunk.__qualname__}",
            "init_args": getattr(self.trunk, "init_args", None),
        }


def _standardised(frames: torch.Tensor, playfield: bool = False) -> torch.Tensor:
    """Each frame's channels less their mean, over their std (n - 1, clamped at ``_FRAME_MIN_STD``).

    With ``playfield`` the mean and std are those of the pixels ``playfield_mask`` keeps
    (above the HUD, outside the car); the whole frame is then standardised by them.
    Two passes over the centred frames, not ``Tensor.std``: its one-pass kernel took ~2.5 ms
    for 64 frames at 48x48 on one core, a tenth of a training step, against ~0.3 ms here;
    the two agree to ~2e-7.
    """
    if playfield:
        # The masked sums as products with the flat mask, over contiguous frames (a uint8 batch
        # converts to channels-last strides): 0.6 ms for 64 frames on one core, against 2.3 ms
        # for a broadcast multiply and sum (the two agree to ~1e-5).
        frames = frames.contiguous()
        mask = playfield_mask(frames.shape[-1])
        count = int(mask.sum())
        mask = mask.to(frames).flatten()
        centred = frames - (frames.flatten(2) @ mask).div_(count)[..., None, None]
        variance = (centred.square().flatten(2) @ mask).div_(count - 1)[..., None, None]
    else:
        centred = frames - frames.mean(dim=(2, 3), keepdim=True)
        variance = centred.square().sum(dim=(2, 3), keepdim=True).div_(frames.shape[2] * frames.shape[3] - 1)
    return centred / variance.sqrt().clamp_min(_FRAME_MIN_STD)  # out of place: autograd saved these


@functools.cache
def playfield_mask(size: int) -> torch.Tensor:
    """``[size, size]``, 1 on the pixels of the road view and 0 on the HUD's rows and the car's
    box (rounded outwards, so that a resized frame's car pixels stay outside)."""
    mask = torch.ones(size, size)
    mask[round(_HUD_TOP * size) :] = 0
    car_rows = slice(math.floor(_CAR_ROWS[0] * size), math.ceil(_CAR_ROWS[1] * size))
    mask[car_rows, math.floor(_CAR_COLUMNS[0] * size) : math.ceil(_CAR_COLUMNS[1] * size)] = 0
    return mask


def _area_resize(frames: torch.Tensor, size: int) -> torch.Tensor:
    """``F.interpolate(frames, size, mode="area")``, bit for bit, and faster for the common 2x
    shrink (96 -> 48): the four pixels of each 2x2 block added in the kernel's order, then
    divided by 4. On 64 frames, one core: 2.6 ms with the conversion from uint8, against 5.8."""
    height, width = frames.shape[-2:]
    if (height, width) != (2 * size, 2 * size):
        return F.interpolate(frames, size=(size, size), mode="area")
    top, bottom = frames[..., 0::2, :], frames[..., 1::2, :]
    total = top[..., 0::2] + top[..., 1::2]
    total += bottom[..., 0::2]
    total += bottom[..., 1::2]
    return total.div_(4)


def _ensemble_mean(members: list[list[torch.Tensor]]) -> list[torch.Tensor]:
    """The ensemble's prediction: per action head, the mean of its heads' log-probabilities."""
    return [torch.stack([m[i].log_softmax(dim=1) for m in members]).mean(dim=0) for i in range(len(members[0]))]


def constructor_arguments(hparams: dict[str, Any]) -> dict[str, Any]:
    """A policy's saved hyperparameters less LightningCLI's own entries (``_class_path``, ...)."""
    return {k: v for k, v in hparams.items() if not k.startswith("_")}


def read_checkpoint(path: str | Path, map_location: str = "cpu") -> dict[str, Any]:
    """A dagger_lightning checkpoint's contents, loaded weights-only (nothing is unpickled).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not a dagger_lightning policy checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"Checkpoint {str(path)!r} does not exist.")
    try:
        checkpoint = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # torch raises many types for a foreign or damaged file
        raise ValueError(
            f"Checkpoint {str(path)!r} cannot be read as a PyTorch checkpoint ({type(error).__name__}); "
            "pass a .ckpt written by `dagger_lightning fit`."
        ) from error
    if not isinstance(checkpoint, dict) or "policy_class" not in checkpoint:
        raise ValueError(
            f"Checkpoint {str(path)!r} was not written by dagger_lightning (no policy class inside); "
            "pass a .ckpt written by `dagger_lightning fit`."
        )
    if not checkpoint["policy_class"].startswith("dagger_lightning."):
        raise ValueError(f"Checkpoint {str(path)!r} names a foreign class {checkpoint['policy_class']!r}.")
    trunk = checkpoint.get("trunk", {}).get("class_path", "dagger_lightning.")
    if not str(trunk).startswith("dagger_lightning."):
        raise ValueError(
            f"Checkpoint {str(path)!r} names a foreign trunk {trunk!r}; only the project's own trunks "
            "(components/trunks.py) are rebuilt from a checkpoint: build yours and load its state_dict."
        )
    return checkpoint


# Constructor arguments that define the action set: a checkpoint only resumes a run that agrees on them.
ACTION_ARGUMENTS = ("action_mode", "steering_buckets", "steer_limit", "gas", "brake")


def check_checkpoint_matches(path: str | Path, class_path: str, init_args: dict[str, Any]) -> dict[str, Any]:
    """Refuse a checkpoint of another architecture or action set than the run configures.

    Args:
        path: the checkpoint.
        class_path: the configured policy class (``module.Class`` or a bare class name).
        init_args: the configured constructor arguments (missing ones take the defaults).

    Returns:
        The checkpoint's contents.
    """
    checkpoint = read_checkpoint(path)
    theirs = checkpoint["policy_class"].rpartition(".")[2]
    mine = class_path.rpartition(".")[2]
    if theirs != mine:
        raise ValueError(
            f"Checkpoint {str(path)!r} holds {theirs} weights, but this run configures {mine}; "
            f"pass --model {theirs} (and the settings of the run that wrote it)."
        )
    defaults = {k: v.default for k, v in inspect.signature(PolicyModule.__init__).parameters.items()}
    hparams = checkpoint.get("hyper_parameters", {})
    for name in ACTION_ARGUMENTS:
        wanted, stored = init_args.get(name, defaults[name]), hparams.get(name, defaults[name])
        if wanted != stored:
            raise ValueError(
                f"Checkpoint {str(path)!r} was trained with --model.{name} {stored}, but this run configures "
                f"{wanted}; a checkpoint resumes only a run with the same action set."
            )
    return checkpoint


def load_policy(path: str | Path, map_location: str = "cpu") -> PolicyModule:
    """Rebuild a policy from a checkpoint alone (weights-only load, no config needed).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not a dagger_lightning policy checkpoint.
    """
    return policy_from_checkpoint(read_checkpoint(path, map_location), path)


def policy_from_checkpoint(checkpoint: dict[str, Any], path: str | Path) -> PolicyModule:
    """``load_policy`` for a checkpoint already read by ``read_checkpoint`` (``path`` names it in errors)."""
    cls = _named_class(checkpoint["policy_class"])
    arguments = constructor_arguments(checkpoint["hyper_parameters"])
    arguments.setdefault("steering_decode", "argmax")  # how checkpoints from before the option acted
    if "trunk" in checkpoint:
        arguments["trunk"] = _trunk(path, checkpoint["trunk"])
    policy = cls(**arguments)
    policy.load_state_dict(checkpoint["state_dict"])
    policy.eval()
    return policy


def _named_class(class_path: str) -> type:
    module_name, _, class_name = class_path.rpartition(".")
    return getattr(importlib.import_module(module_name), class_name)


def _trunk(path: str | Path, spec: dict[str, Any]) -> nn.Module:
    """The injected trunk a checkpoint names, rebuilt from its class and ``init_args``."""
    if spec.get("init_args") is None:
        raise ValueError(
            f"Checkpoint {str(path)!r} holds a trunk of class {spec['class_path']!r} that does not record its "
            "init_args; give the trunk an init_args dict (as components/trunks.py's do), or build it yourself "
            "and load the checkpoint's state_dict."
        )
    cls = _named_class(spec["class_path"])  # read_checkpoint refused any outside dagger_lightning
    if not (isinstance(cls, type) and issubclass(cls, nn.Module)):
        raise ValueError(
            f"Checkpoint {str(path)!r} names a trunk {spec['class_path']!r} that is not a dagger_lightning "
            "nn.Module; only the project's own trunks are rebuilt from a checkpoint."
        )
    return cls(**spec["init_args"])
