# The server and a TURN server for phones outside the server's network.
#
#   MOMART_PUBLIC_HOST=teleop.example.org MOMART_TURN_CREDENTIAL=change-me \
#   MOMART_ADMIN_TOKEN=change-me-too docker compose -f deploy/compose.yaml up -d
#
# Both use the host's network: WebRTC media takes one UDP port per session, which a bridge
# network would have to publish one by one. On a LAN, no TURN is needed (phones reach the server's
# own addresses); over the internet, pages and server relay through coturn.
name: momart

services:
  server:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: momart-server
    network_mode: host
    restart: unless-stopped
    # `docker stop` sends SIGTERM; the server finishes its open episodes first.
    stop_grace_period: 30s
    environment:
      MOMART_BIND: 0.0.0.0:8443
      MOMART_ICE_SERVERS: turn:${MOMART_PUBLIC_HOST:-localhost}:3478?transport=udp
      MOMART_TURN_USERNAME: momart
      MOMART_TURN_CREDENTIAL: ${MOMART_TURN_CREDENTIAL:?set MOMART_TURN_CREDENTIAL to a TURN password}
      MOMART_ADMIN_TOKEN: ${MOMART_ADMIN_TOKEN:?set MOMART_ADMIN_TOKEN for the admin endpoints}
    volumes:
      - episodes:/data/episodes
      - certificates:/data/tls

  turn:
    image: coturn/coturn:4.6
    network_mode: host
    restart: unless-stopped
    command:
      - -n
      - --listening-port=3478
      - --fingerprint
      - --lt-cred-mech
      - --user=momart:${MOMART_TURN_CREDENTIAL:?set MOMART_TURN_CREDENTIAL to a TURN password}
      - --realm=momart
      - --min-port=49160
      - --max-port=49300
      - --no-cli
      - --no-tls
      - --no-dtls

volumes:
  episodes:
  certificates:
