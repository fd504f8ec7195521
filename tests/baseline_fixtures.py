"""Settings shared by the tests that run the ISO baseline end to end through the CLI."""

#: the cpu ISO preset shrunk to seconds: tiny image, 4 features, no CRP, one step (2 train, 2 eval frames)
TINY_ISO = ["--set", "data.image_size=64x48", "--set", "model.feature=4", "--set", "model.decoder_features=32",
            "--set", "model.depthnet_mid=8", "--set", "model.context_prior=false", "--set", "data.with_cp=false",
            "--set", "train.max_steps=1", "--set", "train.checkpoint_every=1", "--set", "preset.eval_batch_size=2",
            "--epochs", "1"]
