"""Demonstration data: the episode store, legacy import, normalisation, augmentation and samples.

``episode.Episode`` (one trajectory in memory), ``store`` (zarr replay-buffer store that verifies
itself: ``EpisodeStore``, ``read_episodes``, ``verify_store``), ``store_writer`` (atomic or durable,
resumable writes: ``write_episodes``, ``EpisodeStoreWriter``), ``chunks`` (chunk files with
checksums), ``legacy`` (the
public ``TrajectoryK/*.npy`` layout: ``import_legacy``, ``export_legacy``), ``normalizer``
(``Normalizer``), ``augmentation`` (rotation about the stage axis: ``rotate_episode`` and batched
torch versions), ``sampler`` (``SamplerConfig``, ``TrainingSampler``), ``plots`` (``dataset show``),
``synthetic`` (physics-free episodes for tests and benchmarks), ``cli`` (``import-legacy``,
``dataset info|show|verify``).
"""
