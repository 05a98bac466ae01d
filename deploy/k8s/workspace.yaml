# The webserver and daemon reach the user code deployment's gRPC server (openego.yaml: openego-user-code).
load_from:
  - grpc_server:
      host: openego-user-code
      port: 4000
      location_name: openego
