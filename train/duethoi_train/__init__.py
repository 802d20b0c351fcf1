"""PyTorch reference of the DuetHOI modules for the duethoi engine: the engine's op semantics
(``ops``, ``rng``, ``diffusion``), the config (``config``), the modules of docs/models.md
(``models``), the hand forward (``hand``), the losses (``losses``), weight files (``export``) and
the parity fixtures the engine's tests load (``fixtures``)."""
