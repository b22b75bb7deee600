"""forksense's library: everything the services share that needs no middleware.

- `contracts`: the class table, the stream table, the protobuf messages and their codec, the model card.
- `lidar`: sensor geometry, destaggering, normals, preprocessing, mounts, Ouster and SemanticKITTI readers.
- `can`: the CAN protocol (DBC codec, E2E protection, send/receive allowlists).
- `scenario`, `config`: scenario files and the YAML -> pydantic config loader.

No module here imports Zenoh, rerun or onnxruntime, and none does I/O at import
(tests/test_import_contract.py). The Zenoh runtime is the `node` package.
"""
