# servotwin: the drive emulator and the tuner service in one image.
#   docker build -t servotwin .
#   docker run --rm servotwin tuner --help
#   docker run --rm servotwin drive-emulator --node 5:lens
FROM python:3.11-slim

# no bytecode in the image, unbuffered stdout (the ready lines are read by supervisors)
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    MPLBACKEND=Agg

WORKDIR /opt/servotwin
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY drive_emulator ./drive_emulator
COPY tuner ./tuner
RUN pip install . && useradd --create-home --uid 1000 servo
USER servo
WORKDIR /home/servo
# drive stores (0x1010 'save') and reports live here when a volume is mounted
VOLUME ["/home/servo/data"]
CMD ["tuner", "--help"]
