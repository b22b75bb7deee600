"""The committed generated code matches proto/ (regenerated with grpc_tools.protoc, byte for byte)."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PROTO = "forksense/v1/forksense.proto"
GENERATED = REPO / "forksense/contracts/pb/forksense/v1/forksense_pb2.py"


def test_generated_python_is_not_stale(tmp_path):
    protoc = pytest.importorskip("grpc_tools.protoc", reason="grpcio-tools (dev extra) is not installed")
    rc = protoc.main(
        ["protoc", f"-I{REPO / 'proto'}", f"--python_out={tmp_path}", str(REPO / "proto" / PROTO)]
    )
    assert rc == 0
    fresh = (tmp_path / "forksense/v1/forksense_pb2.py").read_bytes()
    assert fresh == GENERATED.read_bytes(), (
        "forksense/contracts/pb is stale: run `python -m grpc_tools.protoc -Iproto "
        f"--python_out=forksense/contracts/pb {'proto/' + PROTO}`"
    )


def test_every_message_but_the_parts_starts_with_a_header():
    from forksense.contracts.messages import pb

    parts = {"Header", "StageStamp", "Tensor", "StreamStats"}
    for name, desc in pb.DESCRIPTOR.message_types_by_name.items():
        if name in parts:
            continue
        header = desc.fields_by_name.get("header")
        assert header is not None and header.number == 1, f"{name} must start with a Header"
        assert header.message_type.name == "Header"
