"""The joint detection + scene-flow network of DetFlowTrack (needs the optional extra ``model``: PyTorch).

Nothing here is imported by ``import dft_bench``; import the submodules (``dft_bench.model.api`` for
inference) where torch is installed.
"""
