"""Generated from proto/annotation/v1/annotation.proto by clients/python/generate.sh: do not edit.

``annotation_pb2`` holds the messages, ``annotation_pb2_grpc`` the ``AnnotationStub`` and
``AdminStub`` clients (and the servicer bases).
"""
