"""Building blocks shared by the torch baselines (MonoScene, ISO). Stable interfaces:

* :mod:`.pipeline` (numpy): ``compute_frame_tensors``, ``frustum_index``, ``frustum_class_dists``,
  ``cp_mega_matrix``, ``FrameCache`` -- per-frame derived tensors, golden-exact, cached as ``.npz``;
* :mod:`.data`: ``DataConfig``, ``SSCDataset``, ``collate``, ``to_device`` -- the batch dict contract;
* :mod:`.unet2d`: ``EncoderConfig``, ``UNet2D`` (``net_rgb``), ``import_timm``, the encoder's weights
  (``create_encoder``: timm's pretrained, a file, or random);
* :mod:`.unet3d`: ``flosp`` (one scale), ``UNet3D`` (``net_3d_decoder``) and its blocks;
* :mod:`.losses`: every MonoScene term and ``monoscene_losses(outputs, batch)``;
* :mod:`.trainer`: the ``SSCModel`` contract, ``TrainConfig``, the step budget, ``setup_training`` +
  ``train_step`` (the one setup and step), ``train``;
* :mod:`.loader`: the ``DataLoader`` of training, validation and prediction (batch sampler of the rank split,
  workers, pinned memory);
* :mod:`.sync_bn`: SyncBatchNorm that keeps timm's ``BatchNormAct2d`` whole;
* :mod:`.failures`: ``FailureWatch``, one rank's failure ends every rank;
* :mod:`.distributed`: ``DistInfo``, the device check, the process group, the total batch over ranks and
  passes (``batch_plan``);
* :mod:`.inference`: ``predict``, ``validation_miou``;
* :mod:`.checkpoint_io`: the run's checkpoints and ``load_weights`` (``--weights``, official releases too);
* :mod:`.checkpoints`: the restricted reader of checkpoint files (no pickle payload runs);
* :mod:`.presets` (torch-free): ``Preset`` and the ``--set`` overrides;
* :mod:`.ranks`: self-started CPU ranks (``--ranks``, ``--preset cpu-ranks``);
* :mod:`.runner`: ``TorchBaseline`` (a ``BaselineSpec``), ``run_torch_baseline``;
* :mod:`.fixture`: tiny in-memory procedural rooms for tests.
"""
