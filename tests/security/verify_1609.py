#!/usr/bin/env python3
"""Independent check of what polecam and the moderator sign (TS 103 097 over IEEE 1609.2).

Reads the test PKI (root.cert, aa.cert, *.cert tickets) and a pcap of Ethernet/GeoNetworking
frames, walks the COER encoding itself (IEEE 1609.2-2016 clause 6, ITU-T X.696), and checks
every ECDSA-P256 signature with the `cryptography` package: root self-signed, AA by root,
tickets by AA, and each secured GN packet by its signer over
SHA-256(tbsData) || SHA-256(signer certificate). Prints a JSON summary; exit 1 on any failure.
Nothing here shares code with the Rust implementation.
"""
import hashlib, json, struct, sys, pathlib
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.utils import encode_dss_signature
from cryptography.hazmat.primitives import hashes
from cryptography.exceptions import InvalidSignature


class R:
    def __init__(self, b, at=0):
        self.b, self.at = b, at

    def take(self, n):
        if self.at + n > len(self.b):
            raise ValueError(f"truncated at {self.at}")
        s = self.b[self.at:self.at + n]
        self.at += n
        return s

    def u8(self):
        return self.take(1)[0]

    def length(self):
        f = self.u8()
        if f < 0x80:
            return f
        return int.from_bytes(self.take(f & 0x7f), "big")

    def octets(self):
        return self.take(self.length())

    def uint(self):
        return int.from_bytes(self.octets(), "big")

    def tag(self):
        t = self.u8()
        assert t & 0xC0 == 0x80, f"tag {t:#x}"
        return t & 0x3F


def point(r):
    t = r.tag()
    x = r.take(32)
    assert t in (2, 3), f"point form {t}"
    return ec.EllipticCurvePublicKey.from_encoded_point(ec.SECP256R1(), bytes([t]) + x)


def signature(r):
    assert r.tag() == 0, "ecdsaNistP256Signature"
    assert r.tag() in (0, 2, 3), "rSig form"
    rr = int.from_bytes(r.take(32), "big")
    ss = int.from_bytes(r.take(32), "big")
    return encode_dss_signature(rr, ss)


def certificate(r):
    """Returns (bytes, tbs bytes, issuer digest or None, key, signature, psids)."""
    start = r.at
    assert r.u8() & 0x80, "signature present"
    assert r.u8() == 3 and r.u8() == 0, "version 3, explicit"
    it = r.tag()
    issuer = r.take(8) if it == 0 else (r.u8(), None)[1]
    tbs_start = r.at
    p = r.u8()
    idt = r.tag()
    if idt == 1:
        r.octets()
    r.take(3 + 2 + 4)  # cracaId, crlSeries, validity start
    r.tag(); r.take(2)  # duration
    if p & 0x40:
        assert r.tag() == 0; r.take(10)  # circular region
    if p & 0x20:
        r.u8()
    psids = []
    if p & 0x10:
        for _ in range(r.uint()):
            assert r.u8() == 0
            psids.append(r.uint())
    if p & 0x08:
        assert r.uint() == 1
        gp = r.u8()
        if r.tag() == 0:
            for _ in range(r.uint()):
                r.u8(); r.uint()
        if gp & 0x80: r.uint()
        if gp & 0x40: r.uint()
        if gp & 0x20: r.take(1)
    assert r.tag() == 0 and r.tag() == 0, "verificationKey ecdsaNistP256"
    key = point(r)
    tbs = r.b[tbs_start:r.at]
    sig = signature(r)
    return r.b[start:r.at], tbs, issuer, key, sig, psids


def verify(key, tbs, signer_bytes, sig):
    m = hashlib.sha256(tbs).digest() + hashlib.sha256(signer_bytes).digest()
    try:
        key.verify(sig, m, ec.ECDSA(hashes.SHA256()))
        return True
    except InvalidSignature:
        return False


def digest(b):
    return hashlib.sha256(b).digest()[-8:]


def main(pki, pcap):
    out = {"chain": {}, "packets": 0, "verified": 0, "by_psid": {}, "full_certificate": 0, "failures": []}
    certs = {}
    for f in sorted(pathlib.Path(pki).glob("*.cert")):
        c = certificate(R(f.read_bytes()))
        certs[digest(c[0])] = (f.name, c)
    by_name = {v[0]: v[1] for v in certs.values()}
    root, aa = by_name["root.cert"], by_name["aa.cert"]
    out["chain"]["root self-signed"] = root[2] is None and verify(root[3], root[1], b"", root[4])
    out["chain"]["aa by root"] = aa[2] == digest(root[0]) and verify(root[3], aa[1], root[0], aa[4])
    for name, c in by_name.items():
        if name not in ("root.cert", "aa.cert"):
            out["chain"][f"{name} by aa"] = c[2] == digest(aa[0]) and verify(aa[3], c[1], aa[0], c[4])
    data = pathlib.Path(pcap).read_bytes()
    at = 24
    while at + 16 <= len(data):
        (n,) = struct.unpack_from("<I", data, at + 8)
        frame = data[at + 16: at + 16 + n]
        at += 16 + n
        if frame[12:14] != b"\x89\x47" or frame[14] != 0x12:
            continue
        r = R(frame, 18)
        out["packets"] += 1
        try:
            assert r.u8() == 3 and r.tag() == 1 and r.u8() == 0, "signedData, sha256"
            tbs_start = r.at
            assert r.u8() == 0x40 and r.u8() == 3 and r.tag() == 0
            r.octets()
            hp = r.u8()
            psid = r.uint()
            if hp & 0x40: r.take(8)
            if hp & 0x20: r.take(8)
            if hp & 0x10: r.take(10)
            tbs = frame[tbs_start:r.at]
            st = r.tag()
            if st == 0:
                d = r.take(8)
                signer = certs[d][1]
            else:
                assert r.uint() == 1
                signer = certificate(r)
                out["full_certificate"] += 1
                assert digest(signer[0]) in certs, "signer certificate is one of the PKI's tickets"
            sig = signature(r)
            assert psid in signer[5], f"psid {psid} not permitted"
            if verify(signer[3], tbs, signer[0], sig):
                out["verified"] += 1
                out["by_psid"][str(psid)] = out["by_psid"].get(str(psid), 0) + 1
            else:
                out["failures"].append(f"packet {out['packets']}: bad signature")
        except Exception as e:  # a malformed packet is a failure, reported
            out["failures"].append(f"packet {out['packets']}: {e}")
    ok = all(out["chain"].values()) and out["packets"] > 0 and not out["failures"]
    print(json.dumps(out))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
