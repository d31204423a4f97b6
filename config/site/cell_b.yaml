# Cell B of a two-router site (cell_a.yaml says how the cells fit together): its own
# router, linked to cell A's over TLS as user cell-b, and its own rigs (cell-b-...).
#
#   antisway router --config config/site/cell_b.yaml
#   antisway sim    --config config/site/cell_b.yaml   # and the controller, the tools
#
# The site's CA (config/site/certs/ca.pem, relative to where the router starts) checks
# cell A's certificate. The passwords are EXAMPLES: replace them.

plant:
  configuration: inverted

bus:
  rig: cell-b-1
  topology: router
  mode: client
  listen: [tcp/127.0.0.1:7448]
  connect: [tcp/127.0.0.1:7448]
  credentials:
    sim: {user: sim, password_file: ../secure/sim.password}
    controller: {user: controller, password_file: ../secure/controller.password}
    viewer: {user: viewer, password_file: ../secure/viewer.password}
    operator: {user: operator, password_file: ../secure/operator.password}
  router:
    users_file: ../secure/users.txt   # not cell-b: no one logs in here as the link
    zenoh_config: ../secure/router.json5
    connect: ["tls/localhost:7450#root_ca_certificate_file=config/site/certs/ca.pem"]
    login: {user: cell-b, password_file: cell-b.password}
