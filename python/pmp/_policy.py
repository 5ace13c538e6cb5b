"""pmp.Policy: a trained policy from a checkpoint, asked with NumPy observations."""

from __future__ import annotations

import os
from typing import Any, Dict, Optional

from ._writer import _intrinsics


class Policy:
    """A trained pmp policy (the EMA weights of a checkpoint) that answers observations with
    action chunks: the same code `pmp serve` and `pmp eval` run (evaluate::PolicyRunner), so a
    notebook or a robot loop in Python gets the chunks the C++ tools would.

        policy = pmp.Policy("runs/pmp")          # newest checkpoint of a run, or a .pt file
        policy.metadata["cameras"]               # what it reads, at which sizes
        chunk = policy.act({
            "cameras": {"static": {"rgb": rgb,             # uint8 (H, W, 3)
                                   "depth": depth,         # float32 (H, W) metres
                                   "intrinsics": K,        # pmp.Intrinsics or a dict
                                   "camera_to_world": T}}, # (4, 4) row-major, metres
            "state": joints,                               # float32 (state_dim,)
            "instruction": "open the drawer"}, seed=0)
        chunk["actions"]                         # float32 (horizon, action_dim), dataset units

    Needs a pmp built with LibTorch (PMP_WITH_TORCH=ON); LibTorch loads when the first Policy
    is made, not at `import pmp`. Options: sampling_steps (DDIM steps, 0: the policy's),
    samples and sample_reduce ("medoid" or "mean") and medoid_neighbours (several chunks per
    request reduced to one), temperature (initial-noise scale), check_image_size,
    unknown_instruction_as_none. Bad observations raise pmp.InvalidArgumentError naming the
    camera and field; a missing or foreign checkpoint raises pmp.Error."""

    def __init__(self, checkpoint: "os.PathLike[str] | str", **options: Any) -> None:
        try:
            from . import _pmp_policy
        except ImportError as e:
            raise ImportError(
                "pmp.Policy needs pmp built with LibTorch (cmake -DPMP_WITH_TORCH=ON); this "
                f"package has no policy module ({e})") from None
        self._runner = _pmp_policy.Runner(os.fspath(checkpoint), dict(options))

    @property
    def metadata(self) -> Dict[str, Any]:
        """What the policy expects, as `pmp serve` reports it: cameras (name, height, width,
        inputs), observation_keys, action_key, action_dim, horizon, state_dim, language,
        sampling_steps, variant, normalization, policy_config and checkpoint."""
        return self._runner.metadata

    @property
    def checkpoint(self) -> Dict[str, Any]:
        """The checkpoint that was read: run_dir, file, step, variant and the training
        dataset's identity."""
        return self._runner.checkpoint

    def act(self, observation: Dict[str, Any], seed: Optional[int] = None) -> Dict[str, Any]:
        """The action chunk for one observation: a dict with "actions" float32
        (horizon, action_dim) in the dataset's units (rad, m), "seed" (the DDIM noise seed
        used: pass it again for the same chunk), "checkpoint_step", "timing" (prepare_ms,
        queue_ms, model_ms) and, for a policy with an object-state probe,
        "object_state_estimate" (D,). The observation: "cameras" {name: {"rgb" uint8 (H, W, 3),
        "depth" float32 (H, W) metres or uint16 with "depth_scale" metres per unit,
        "intrinsics", "camera_to_world" (4, 4), or a ready "pointmap" float32 (H, W, 3)}},
        "state" float32 (state_dim,), "instruction" str, "language_embedding" float32 (dim,),
        "extra" {key: array}. The GIL is released while the model runs."""
        cameras = observation.get("cameras")
        if cameras:
            observation = dict(observation, cameras={
                name: dict(cam, intrinsics=_intrinsics(cam["intrinsics"]))
                if "intrinsics" in cam else cam for name, cam in cameras.items()})
        return self._runner.act(observation, seed)

    def __repr__(self) -> str:
        c = self.checkpoint
        return f"pmp.Policy({c.get('file', '?')!r}, step {c.get('step', '?')})"
