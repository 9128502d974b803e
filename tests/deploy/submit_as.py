"""One SubmitEpisodes call over mutual TLS with a given client certificate, for an episode of a
given actor id: prints the call's status code and message. tls_test.sh uses it to show that the
learner, under tls.bind_actor_ids, refuses episodes an actor sends under another actor's name.

    submit_as.py PROTO TARGET CA CERT KEY TOKEN ACTOR_ID

Runs in a venv with grpcio and grpcio-tools (.venv-alfworld); stubs are generated from PROTO.
"""
import os
import sys

import grpc

REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
sys.path.insert(0, os.path.join(REPO, "env", "alfworld"))
from alfworld_service import load_stubs  # generates stubs from a proto, as the env service does


def main(proto, target, ca, cert, key, token, actor_id):
    pb, pb_grpc = load_stubs(proto)
    read = lambda path: open(path, "rb").read()
    credentials = grpc.ssl_channel_credentials(read(ca), read(key), read(cert))
    stub = pb_grpc.LearnerServiceStub(grpc.secure_channel(target, credentials))
    step = pb.Step(goal=b"put a mug in the sink", description=b"a kitchen", candidates=[b"look"], chosen=0,
                   behaviour_logp=0.0, value=0.0, reward=0.0, done=True)
    episode = pb.Episode(id=pb.EpisodeId(actor_id=actor_id, incarnation=1, seq=1), policy_version=0,
                         task_type="pick_and_place_simple", game=b"submit_as", steps=[step])
    try:
        response = stub.SubmitEpisodes(pb.SubmitRequest(protocol_version=1, episodes=[episode]),
                                       metadata=[("authorization", f"Bearer {token}")], timeout=30)
        print(f"OK {len(response.acks)} acks")
    except grpc.RpcError as e:
        print(f"{e.code().name} {e.details()}")


if __name__ == "__main__":
    main(*sys.argv[1:8])
