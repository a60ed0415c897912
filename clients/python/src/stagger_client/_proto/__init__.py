"""Generated from proto/annotation/v1/annotation.proto and proto/expert/v1/expert.proto by
clients/python/generate.sh: do not edit.

``annotation_pb2`` holds the messages of the annotation API, ``annotation_pb2_grpc`` the
``AnnotationStub`` and ``AdminStub`` clients (and the servicer bases). ``expert_pb2`` and
``expert_pb2_grpc`` are the expert worker protocol: its messages, the ``ExpertWorkerStub`` client
and the ``ExpertWorkerServicer`` base a worker implements.
"""
