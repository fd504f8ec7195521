"""Building blocks shared by the torch baselines (MonoScene, ISO). Stable interfaces:

* :mod:`.pipeline` (numpy): ``compute_frame_tensors``, ``frustum_index``, ``frustum_class_dists``,
  ``cp_mega_matrix``, ``FrameCache`` -- per-frame derived tensors, golden-exact, cached as ``.npz``;
* :mod:`.data`: ``DataConfig``, ``SSCDataset``, ``collate``, ``to_device`` -- the batch dict contract;
* :mod:`.unet2d`: ``EncoderConfig``, ``UNet2D`` (``net_rgb``), ``import_timm``;
* :mod:`.unet3d`: ``flosp`` (one scale), ``UNet3D`` (``net_3d_decoder``) and its blocks;
* :mod:`.losses`: every MonoScene term and ``monoscene_losses(outputs, batch)``;
* :mod:`.trainer`: the ``SSCModel`` contract, ``TrainConfig``, ``train``, ``predict``, ``load_weights``;
* :mod:`.runner`: ``Preset``, ``TorchBaseline`` (a ``BaselineSpec``), ``run_torch_baseline``;
* :mod:`.fixture`: tiny in-memory procedural rooms for tests.
"""
