// A socktap application for the Vanetza interop test (tests/interop/vanetza.sh): decodes what
// arrives on one BTP port (DENM 2002, CPM 2009) with Vanetza's own asn1c decoders and prints
// one line per packet. Stock socktap only has a CAM application.
#ifndef ITS_DUMP_APPLICATION_HPP
#define ITS_DUMP_APPLICATION_HPP

#include "application.hpp"

class ItsDumpApplication : public Application
{
public:
    explicit ItsDumpApplication(uint16_t port);
    PortType port() override;
    void indicate(const DataIndication&, UpPacketPtr) override;

private:
    uint16_t port_;
};

#endif
