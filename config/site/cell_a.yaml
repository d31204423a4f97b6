# Two routers, one site (docs/faults.md, "Two routers, one site"): the site grows past one
# machine as cells, each with its own `antisway router` and its own rigs; cell B's router
# links to this one, cell A's, over TLS. Each router enforces config/secure/router.json5:
# its own clients' rights, and on the link only the other cell's telemetry (never cmd,
# target or reload). Rigs are named by cell: cell-a-... here, cell-b-... there.
#
#   antisway router --config config/site/cell_a.yaml
#   antisway sim    --config config/site/cell_a.yaml   # and the controller, the tools
#
# The link's TLS certificate (CN cell-a, naming the host cell B connects to) and the
# site's CA: make them as docs/faults.md says; the paths below are relative to where the
# router starts (here: the repository's root). The passwords are EXAMPLES: replace them.

plant:
  configuration: inverted

bus:
  rig: cell-a-1
  topology: router
  mode: client
  listen:
    - tcp/127.0.0.1:7447   # this cell's nodes and tools
    - "tls/localhost:7450#listen_certificate_file=config/site/certs/cell-a.pem;listen_private_key_file=config/site/certs/cell-a.key"  # cell B's router
  connect: [tcp/127.0.0.1:7447]
  credentials:
    sim: {user: sim, password_file: ../secure/sim.password}
    controller: {user: controller, password_file: ../secure/controller.password}
    viewer: {user: viewer, password_file: ../secure/viewer.password}
    operator: {user: operator, password_file: ../secure/operator.password}
  router:
    users_file: cell_a_users.txt   # the site's users and cell B's router (cell-b)
    zenoh_config: ../secure/router.json5
