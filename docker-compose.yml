# servotwin deployment: a Zenoh router with access control, emulated drives, the tuner.
#
#   docker compose up --build
#   # then, from anywhere that reaches port 7447, as the operator:
#   #   get servo/@v1/udp-5/tune  with a TuneRequest JSON payload
#
# CAN runs over udp_multicast between the "drives" and "tuner" containers (same bridge
# network; the multicast group and port below are the project's defaults). To use a
# real or virtual SocketCAN bus instead, put both services on the host network and
# switch the interface (needs `ip link add dev vcan0 type vcan && ip link set up vcan0`
# on the host):
#
#   drives:
#     network_mode: host
#     command: [drive-emulator, --config, /etc/servotwin/drives.json,
#               --interface, socketcan, --channel, vcan0, --mode, lockstep]
#   tuner:
#     network_mode: host
#     command: [tuner, serve, --interface, socketcan, --channel, vcan0, --lockstep,
#               --connect, "tcp/127.0.0.1:7447", ...]      # the router's port on the host
#
# Passwords are in deploy/zenoh/users.txt (the router's dictionary) and, for the tuner's
# own login, in the secret file deploy/zenoh/tuner.password (mounted as
# /run/secrets/zenoh_password, never on a command line): change both for a real site.
# tests/test_compose.py runs the commands below as local processes (no Docker engine).
#
# Two sites: `docker compose --profile two-sites up --build` adds site B -- its own
# router (zenoh-b, deploy/zenoh/site-b/: site B's logins and ACL; it connects to site
# A's router "zenoh"), its own bus on its own network (drives-b) and its own service
# (tuner-b, drives siteb-<node>). A client of either router (7447: site A, 7448: site
# B) lists, watches and tunes the drives of both sites, each router's ACL applying.
name: servotwin

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    # router.json5: usrpwd auth (users.txt) and ACL (only "operator" may query tune)
    command: ["-c", "/etc/zenoh/router.json5"]
    working_dir: /etc/zenoh
    volumes:
      - ./deploy/zenoh:/etc/zenoh:ro
    ports:
      - "7447:7447/tcp"
    networks: [servo]

  drives:
    build: .
    image: servotwin:latest
    restart: unless-stopped
    # lens (node 5, LPP), robot arm (6, 2DOF PID) and paddle (7, SAC with its minor PD
    # loop) in one process, listed in deploy/drives.json; lockstep on SYNC; their 0x1010
    # stores persist in the volume
    command: [drive-emulator, --config, /etc/servotwin/drives.json,
              --interface, udp_multicast, --channel, "239.74.163.12", --port, "43114",
              --mode, lockstep, --store, "/home/servo/data/drive-{node}.json"]
    volumes:
      - ./deploy/drives.json:/etc/servotwin/drives.json:ro
      - drive-store:/home/servo/data
    networks: [servo]

  tuner:
    image: servotwin:latest
    restart: unless-stopped
    depends_on: [zenoh, drives]
    # the CANopen master of the bus and the Zenoh face of its drives; a client of the
    # router as user "tuner"; remote tuning enabled (the ACL limits it to "operator")
    command: [tuner, serve,
              --interface, udp_multicast, --channel, "239.74.163.12", --port, "43114",
              --lockstep, --speed, "1",
              --connect, "tcp/zenoh:7447", --zenoh-user, tuner,
              --zenoh-password-file, /run/secrets/zenoh_password,
              --enable-remote-tuning]
    secrets: [zenoh_password]
    networks: [servo]

  # ---- site B (profile two-sites) ------------------------------------------------
  zenoh-b:
    image: eclipse/zenoh:1.10.2
    profiles: [two-sites]
    restart: unless-stopped
    depends_on: [zenoh]
    # site-b/router.json5: connects to tcp/zenoh:7447 (site A), logging in as "site-b"
    command: ["-c", "/etc/zenoh/router.json5"]
    working_dir: /etc/zenoh
    volumes:
      - ./deploy/zenoh/site-b:/etc/zenoh:ro
    ports:
      - "7448:7447/tcp"
    networks: [servo, servo-b]

  drives-b:
    image: servotwin:latest
    profiles: [two-sites]
    restart: unless-stopped
    depends_on: [drives]              # its image is built by "drives"
    command: [drive-emulator, --node, "5:lens",
              --interface, udp_multicast, --channel, "239.74.163.13", --port, "43115",
              --mode, lockstep]
    networks: [servo-b]

  tuner-b:
    image: servotwin:latest
    profiles: [two-sites]
    restart: unless-stopped
    depends_on: [zenoh-b, drives-b]
    command: [tuner, serve,
              --interface, udp_multicast, --channel, "239.74.163.13", --port, "43115",
              --bus-name, siteb, --lockstep, --speed, "1",
              --connect, "tcp/zenoh-b:7447", --zenoh-user, tuner,
              --zenoh-password-file, /run/secrets/zenoh_password_b,
              --enable-remote-tuning]
    secrets: [zenoh_password_b]
    networks: [servo-b]

secrets:
  zenoh_password:
    file: ./deploy/zenoh/tuner.password
  zenoh_password_b:
    file: ./deploy/zenoh/site-b/tuner.password

volumes:
  drive-store: {}

networks:
  servo:
    driver: bridge
  servo-b:                            # site B's own network (its CAN bus stays there)
    driver: bridge
