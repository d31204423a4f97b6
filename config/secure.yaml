# The demo rig on a secured site: an `antisway router` with user/password authentication
# (Zenoh usrpwd) and access control (default deny) is the meeting point; the sim, the
# controller and every tool are its clients, each with its own login. Multicast
# scouting is off everywhere. docs/deployment.md walks through it.
#
#   antisway router     --config config/secure.yaml
#   antisway sim        --config config/secure.yaml
#   antisway controller --config config/secure.yaml
#   antisway target     --config config/secure.yaml 0.3 0 0
#
# The passwords under secure/ are EXAMPLES, public in this repository: replace them
# (users.txt and the *.password files) before this config guards anything.

plant:
  configuration: inverted

bus:
  rig: demo
  topology: router
  mode: client
  listen: [tcp/127.0.0.1:7447]   # the router
  connect: [tcp/127.0.0.1:7447]  # every node and tool
  credentials:
    sim: {user: sim, password_file: secure/sim.password}
    controller: {user: controller, password_file: secure/controller.password}
    viewer: {user: viewer, password_file: secure/viewer.password}      # echo, record, view
    operator: {user: operator, password_file: secure/operator.password}  # target, run, view --tune
  router:
    users_file: secure/users.txt
    zenoh_config: secure/router.json5
