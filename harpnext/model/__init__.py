"""The HARP-NeXt network: projection, device-side pre-processing, layers, blocks, encoder, backbone,
head, the assembled network, and its BatchNorm-folded inference copy."""
