"""Checkpoints in PyTorch Lightning's on-disk layouts, written without Lightning (test helper).

:func:`fake_lightning` puts modules named like Lightning 1.4.9's into ``sys.modules`` (through a pytest
``monkeypatch``) with classes whose every construction / state / item path appends to :data:`CALLS`, so a
test can pickle class-keyed callbacks, ``AttributeDict`` hyper-parameters and objects whose reduction calls a
function, then check that loading ran none of it.
"""

from __future__ import annotations

import collections
import sys
import types

import pytest
import torch

#: every call into the fake Lightning modules lands here; a loader that executes anything would fill it
CALLS: list[str] = []


def _sentinel(*args):  # noqa: ANN002, ANN202 - what a malicious or merely active __reduce__ would run
    CALLS.append(f"sentinel{args}")
    return args


class _Recording:
    """Base of the fake Lightning classes: every construction / state / item path records a call."""

    def __new__(cls, *args, **kwargs):  # noqa: ANN002, ANN003, ANN204
        CALLS.append(f"{cls.__name__}.__new__")
        return super().__new__(cls)

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003
        CALLS.append(f"{type(self).__name__}.__init__")

    def __setstate__(self, state) -> None:  # noqa: ANN001
        CALLS.append(f"{type(self).__name__}.__setstate__")
        self.__dict__.update(state)


def fake_lightning(monkeypatch: pytest.MonkeyPatch) -> types.SimpleNamespace:
    """Modules named like Lightning 1.4.9's, with classes that record every call, put in sys.modules."""
    def module(name: str) -> types.ModuleType:
        mod = types.ModuleType(name)
        monkeypatch.setitem(sys.modules, name, mod)
        return mod

    for name in ("pytorch_lightning", "pytorch_lightning.callbacks", "pytorch_lightning.utilities",
                 "pytorch_lightning.trainer"):
        module(name)
    mc_mod = module("pytorch_lightning.callbacks.model_checkpoint")
    es_mod = module("pytorch_lightning.callbacks.early_stopping")
    parsing = module("pytorch_lightning.utilities.parsing")
    states = module("pytorch_lightning.trainer.states")

    class ModelCheckpoint(_Recording):
        pass

    class EarlyStopping(_Recording):
        pass

    class AttributeDict(dict):
        """As Lightning's: a dict with attribute access (pickled as NEWOBJ + SETITEMS)."""

        def __setitem__(self, key, value) -> None:  # noqa: ANN001
            CALLS.append("AttributeDict.__setitem__")
            super().__setitem__(key, value)

        def __setstate__(self, state) -> None:  # noqa: ANN001
            CALLS.append("AttributeDict.__setstate__")

    class RunningStage(_Recording):
        """An object whose reduction calls a function: loading it must not run that function."""

        def __reduce__(self):  # noqa: ANN204
            return (_sentinel_fn, ("trainer state",))

    def _sentinel_fn(*args):  # noqa: ANN002, ANN202
        return _sentinel(*args)

    for mod, cls in ((mc_mod, ModelCheckpoint), (es_mod, EarlyStopping), (parsing, AttributeDict),
                     (states, RunningStage)):
        cls.__module__ = mod.__name__
        cls.__qualname__ = cls.__name__
        setattr(mod, cls.__name__, cls)
    _sentinel_fn.__module__, _sentinel_fn.__qualname__ = states.__name__, "_sentinel_fn"
    states._sentinel_fn = _sentinel_fn
    return types.SimpleNamespace(ModelCheckpoint=ModelCheckpoint, EarlyStopping=EarlyStopping,
                                 AttributeDict=AttributeDict, RunningStage=RunningStage)


def lightning_149_blob(state_dict: dict, pl: types.SimpleNamespace) -> dict:
    """``state_dict`` in the layout Lightning 1.4.9 writes (``CheckpointConnector.dump_checkpoint``, MonoScene's
    release): class-keyed callback states, AdamW and MultiStepLR states (of a small stand-in network, whose
    milestones are a ``collections.Counter``), ``AttributeDict`` hyper-parameters, version, epoch, step."""
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4, weight_decay=1e-4)
    net(torch.randn(2, 3)).sum().backward()
    opt.step()
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=[20], gamma=0.1)
    sched_state = sched.state_dict()
    assert isinstance(sched_state["milestones"], collections.Counter)  # the Counter the issue names
    hparams = pl.AttributeDict()
    dict.update(hparams, {"feature": 200, "dataset": "NYU", "full_scene_size": (60, 36, 60),
                          "class_weights": torch.rand(12), "project_scale": 2})
    blob = {
        "epoch": 29, "global_step": 23850, "pytorch-lightning_version": "1.4.9",
        "state_dict": state_dict,
        "callbacks": {pl.ModelCheckpoint: {"monitor": "val/mIoU", "best_model_score": torch.tensor(0.2642),
                                           "best_model_path": "/x/epoch=029.ckpt",
                                           "current_score": torch.tensor(0.25), "dirpath": "/x"},
                      pl.EarlyStopping: {"wait_count": 0, "stopped_epoch": 0}},
        "optimizer_states": [opt.state_dict()],
        "lr_schedulers": [sched_state],
        "native_amp_scaling_state": {},
        "hparams_name": "kwargs",
        "hyper_parameters": hparams,
        "trainer_stage": pl.RunningStage(),
    }
    CALLS.clear()  # building the objects above ran their constructors; from here on nothing may run
    return blob


